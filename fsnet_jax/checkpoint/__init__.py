"""Reading official PyTorch checkpoints without PyTorch, and orbax checkpoints of this project."""
