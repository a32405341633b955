"""FSNet training: losses, batch sampling, input pipeline, state, steps, checkpoints, logging.

Modules, one concept each (import the one you need; `trainer` ties them together):
- `losses`: the paper's soft-L1 and its ablation losses (L1, weighted cross-entropy, RE1).
- `bin_sampler`: which pair and which hypothesis each training example is (binned by pose error).
- `input_pipeline`: the grain pipeline that turns (seed, step) into batches; checkpointable.
- `train_state`: the one pytree a run carries (params, batch_stats, opt_state, step, rng).
- `steps`: pure jit-compiled `train_step` / `eval_step`.
- `checkpointing`: orbax managers (last k + best) with the data-iterator state.
- `metrics_log`: metrics.jsonl, TensorBoard event files and the final PNG of the curves.
- `validation`: the hypothesis the model prefers per held-out pool, and its mAA.
- `defaults`: the paper's training settings every `configs/*.py` starts from.
- `distributed`: `jax.distributed` start-up, barriers between processes, preemption.
- `data_setup`: synthetic data generated on first use; the training and validation pairs.
- `state_setup`: mesh, shardings, the replicated state (fresh, fine-tuned or resumed), jitted steps.
- `trainer`: the training loop `train(config, workdir)` behind `train.py`.
"""
