"""`FSNetScorer`: jit-compiled, chunked scoring of hypothesis pools with FSNet.

`encode` runs once per pair; hypotheses are scored in fixed-size chunks (the last one padded), so
any number of hypotheses compiles once per chunk size. How the programs run is decided apart:
the backend policy in `runtime.scoring_backend`, the host kernel's pipeline in
`runtime.host_scoring`; FSNet's preferred hypothesis is `ranking.best_hypothesis`.
"""

from __future__ import annotations

import functools
import os
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from fsnet_jax.deprecations import renamed_keywords
from fsnet_jax.errors import InputError
from fsnet_jax.models.fsnet import FSNet, Geometry, PairFeatures, with_winograd_filters
from fsnet_jax.preprocessing import preprocess
from fsnet_jax.ranking import BestHypothesis, best_hypothesis
from fsnet_jax.runtime.cpu_memory import keep_freed_memory_mapped, run_cpu_computations_inline
from fsnet_jax.runtime.host_scoring import score_chunks_host
from fsnet_jax.runtime.score_maps import score_maps_cpu
from fsnet_jax.runtime.scoring_backend import cpu_update_rows, scoring_backend
from fsnet_jax.runtime.xla_options import scoring_cpu_options


def check_fundamentals(fundamentals: Any, name: str = "fundamentals") -> np.ndarray:
    """[N, 3, 3] (or a single [3, 3]) float array -> float32 [N, 3, 3]; clear error otherwise."""
    arr = np.asarray(fundamentals)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (3, 3):
        raise InputError(f"{name}: expected an [N, 3, 3] array of matrices, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        raise InputError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    return arr.astype(np.float32)


def _vector2(value: Any, name: str) -> np.ndarray:
    arr = np.asarray(value, np.float32).reshape(-1)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: expected 2 finite numbers (x, y), got {value!r}")
    return arr


@functools.lru_cache(maxsize=16)
def _compiled_functions(model: FSNet):
    """The jitted phases of `model`, shared by every scorer of the same architecture (so a second
    scorer in the same process reuses the compiled code)."""
    cpu = jax.default_backend() == "cpu"
    # On the CPU, the library for dots and convolutions that measured faster on this kind of CPU
    # (`xla_options.cpu_library_options`).
    options = scoring_cpu_options() if cpu else None
    jit = functools.partial(jax.jit, compiler_options=options)
    encode = jit(lambda v, a, b: jax.tree.map(
        lambda x: x[0], model.apply(v, a, b, method=FSNet.encode)))
    score = jit(lambda v, pair, f, geo: model.apply(v, pair, f, geo, method=FSNet.score))
    samples = jit(lambda v, f, geo: model.apply(v, f, geo, method=FSNet.hypothesis_samples))
    # Only the host path calls `head`; the update on tiles of query rows is faster on the CPU,
    # one batched program elsewhere (a host kernel forced on an accelerator).
    rows = cpu_update_rows(options, os.environ.get("XLA_FLAGS", "")) if cpu else None
    head = jit(lambda v, pair, ma, mb, ok: model.apply(v, pair, ma, mb, ok, update_rows=rows,
                                                       method=FSNet.head))
    return encode, score, samples, head


class FSNetScorer:
    """Scores fundamental-matrix hypotheses for image pairs with FSNet.

    Args:
      config: model config (`fsnet_jax.config.official_model_config` fields).
      variables: {'params', 'batch_stats'} as `fsnet_jax.load_checkpoint` returns.
      chunk_size: hypotheses per compiled call; the last chunk is padded to a power of two.
        Larger chunks use more memory (on CPU a few MB per hypothesis with the host kernel, about
        0.2 GB per hypothesis on the pure-JAX path, which materialises the gathered values).
      score_maps: epipolar logits from per-pair score maps (fast) or gathered keys (less memory).
      epipolar_kernel: 'auto' (the fused host kernel of `fsnet_jax.runtime.epipolar_kernel`
        when JAX runs on the CPU, otherwise the pure-JAX path), 'host' or 'xla'. Both give the
        same numbers; XLA's CPU gathers are too slow for the per-hypothesis sampling.

    On the CPU, the extractor's 3x3 stride-1 convolutions use Winograd's algorithm where it
    measured faster (`FSNET_JAX_WINOGRAD=on|off|auto`, read when a scorer is made). Those choices
    are the backend policy's (`runtime.scoring_backend`, the scorer's `backend`); the host path's
    pipeline is `runtime.host_scoring`.
    """

    def __init__(self, config: ml_collections.ConfigDict, variables: dict[str, Any],
                 chunk_size: int = 16, score_maps: bool = True, epipolar_kernel: str = "auto"):
        if chunk_size < 1:
            raise InputError(f"chunk_size must be >= 1, got {chunk_size}")
        # Before the first JAX call below, in case this is the process's first (it only takes
        # effect then); without it the encode page-faults its temporaries every call.
        run_cpu_computations_inline()
        self.config = config
        if jax.default_backend() == "cpu":
            # Without it every call page-faults its buffers in afresh (runtime.cpu_memory).
            keep_freed_memory_mapped()
        # The backend policy: the environment is read (and checked) on every backend.
        self.backend = scoring_backend(str(config.dtype), score_maps, epipolar_kernel)
        winograd = self.backend.winograd
        self.model = FSNet.from_config(config, score_maps=score_maps, winograd=winograd)
        self.variables = variables
        self.chunk_size = int(chunk_size)
        self.epipolar_kernel = self.backend.epipolar_kernel
        self._encode, self._score, self._samples, self._head = _compiled_functions(self.model)
        if self.epipolar_kernel == "host":
            # The host path makes the score maps itself (`runtime.score_maps.score_maps_cpu`),
            # so XLA's encode leaves them out.
            self._encode = _compiled_functions(
                FSNet.from_config(config, score_maps=False, winograd=winograd))[0]

    @property
    def variables(self) -> dict[str, Any]:
        """The model's {'params', 'batch_stats'}; assigning new ones (e.g. a training run's
        validation) also recomputes what the encode derives from them once."""
        return self._variables

    @variables.setter
    def variables(self, variables: dict[str, Any]) -> None:
        self._variables = variables
        # The Winograd convolutions' transformed kernels, once per set of weights rather than
        # in every encode (`fsnet.with_winograd_filters`).
        self._encode_variables = with_winograd_filters(self.model, variables)

    @property
    def image_size(self) -> int:
        return int(self.config.image_size)

    @property
    def resize(self) -> str:
        """The model's input resampling (`preprocessing.RESIZE_MODES`)."""
        return str(self.config.get("resize", "bilinear"))

    # ------------------------------------------------------------------------------------------

    @renamed_keywords(image_a="image0", image_b="image1")
    def encode(self, image0: Any, image1: Any) -> PairFeatures:
        """Per-pair features of two preprocessed [1, S, S, 3] float32 images (no batch axis)."""
        s = self.image_size
        for name, img in (("image0", image0), ("image1", image1)):
            if tuple(np.shape(img)) != (1, s, s, 3):
                raise InputError(f"{name}: expected a preprocessed [1, {s}, {s}, 3] float32 NHWC "
                                 f"image, got shape {tuple(np.shape(img))}")
        pair = self._encode(self._encode_variables, jnp.asarray(image0, jnp.float32),
                            jnp.asarray(image1, jnp.float32))
        if self.epipolar_kernel == "host":
            pair = pair._replace(**{name: ctx._replace(
                scores=score_maps_cpu(np.asarray(ctx.q), np.asarray(ctx.keys)))
                for name, ctx in (("ctx_ab", pair.ctx_ab), ("ctx_ba", pair.ctx_ba))})
        return pair

    def score_encoded(self, pair: PairFeatures, fundamentals: Any, geometry: Geometry,
                      progress: bool = False) -> np.ndarray:
        """Scores hypotheses on an encoded pair.

        Args:
          pair: from `encode`.
          fundamentals: [N, 3, 3] in original pixels, x_B^T F x_A = 0.
          geometry: crop offsets and scales, [2] each.
          progress: show a progress bar over chunks.
        Returns:
          [N, 2] float32 (translation, rotation) predicted errors, degrees; NaN rows (with a
          warning) for hypotheses that are not finite.
        """
        fs = check_fundamentals(fundamentals)
        n = fs.shape[0]
        bad = ~np.isfinite(fs).all(axis=(1, 2))
        if bad.any():
            warnings.warn(f"{int(bad.sum())} of {n} hypotheses are not finite; they score NaN",
                          RuntimeWarning, stacklevel=2)
        if n == 0:
            return np.zeros((0, 2), np.float32)
        # Full chunks of `chunk_size`; the remainder is padded up to a power of two (at most
        # chunk_size), so N compiles at most 1 + log2(chunk_size) shapes and a single hypothesis
        # does not pay for a whole chunk.
        c = self.chunk_size
        bounds = [(i, c) for i in range(0, n - n % c, c)]
        if n % c:
            bounds.append((n - n % c, min(c, 1 << (n % c - 1).bit_length())))
        geometry = Geometry(*(jnp.asarray(x, jnp.float32) for x in geometry))
        eye = np.eye(3, dtype=np.float32)
        chunks, reals = [], []
        for start, size in bounds:
            chunk = fs[start:start + size]
            reals.append(len(chunk))
            if len(chunk) < size:
                chunk = np.concatenate([chunk, np.repeat(eye[None], size - len(chunk), axis=0)])
            chunks.append(jnp.asarray(chunk))
        steps = range(len(chunks))
        if progress:
            from tqdm import tqdm

            steps = tqdm(steps, desc="scoring", unit="chunk")
        try:
            if self.epipolar_kernel == "xla":
                out = [self._score(self.variables, pair, chunks[i], geometry) for i in steps]
            else:
                out = score_chunks_host(
                    lambda c: self._samples(self.variables, c, geometry),
                    lambda *head_args: self._head(self.variables, *head_args),
                    pair, chunks, self.chunk_size, self.model.map_size, steps)
        finally:
            if progress:
                steps.close()  # also when a chunk fails: no bar left open
        return np.asarray(jnp.concatenate([o[:real] for o, real in zip(out, reals, strict=True)]))

    @renamed_keywords(image_a="image0", image_b="image1", disp_a="disp0", scale_a="scale0",
                      disp_b="disp1", scale_b="scale1")
    def score_preprocessed(self, image0: Any, image1: Any, fundamentals: Any, disp0: Any,
                           scale0: Any, disp1: Any, scale1: Any, progress: bool = False
                           ) -> np.ndarray:
        """Scores hypotheses on already preprocessed images.

        Args:
          image0, image1: [1, S, S, 3] float32 NHWC, ImageNet-normalised RGB.
          fundamentals: [N, 3, 3] in ORIGINAL pixels of the images before crop and resize.
          disp0, scale0, disp1, scale1: [2] each, the official crop offset (original pixels)
            and resize factor (network pixels per original pixel).
        Returns:
          [N, 2] float32 (translation, rotation) predicted errors, degrees.
        """
        geometry = Geometry(_vector2(disp0, "disp0"), _vector2(scale0, "scale0"),
                            _vector2(disp1, "disp1"), _vector2(scale1, "scale1"))
        fs = check_fundamentals(fundamentals)
        pair = self.encode(image0, image1)
        return self.score_encoded(pair, fs, geometry, progress)

    @renamed_keywords(image_a="image0", image_b="image1")
    def score_images(self, image0: np.ndarray, image1: np.ndarray, fundamentals: Any,
                     progress: bool = False) -> np.ndarray:
        """Scores hypotheses on raw images.

        Args:
          image0, image1: uint8 images of any size: HxWx3 RGB, HxW / HxWx1 grayscale or HxWx4
            RGBA.
          fundamentals: [N, 3, 3] with x1^T F x0 = 0 in pixels of these images.
        Returns:
          [N, 2] float32 (translation, rotation) predicted errors, degrees.
        """
        fs = check_fundamentals(fundamentals)
        pa = preprocess(image0, self.image_size, "image0", self.resize)
        pb = preprocess(image1, self.image_size, "image1", self.resize)
        return self.score_preprocessed(pa.image, pb.image, fs, pa.disp, pa.scale, pb.disp,
                                       pb.scale, progress)

    # ------------------------------------------------------------------------------------------

    @staticmethod
    @renamed_keywords(K_a="K0", K_b="K1")
    def essential_to_fundamental(essentials: Any, K0: Any, K1: Any) -> np.ndarray:
        """F = K1^-T E K0^-1 for [N, 3, 3] (or [3, 3]) essential matrices; [N, 3, 3] float64."""
        from fsnet_jax.geometry.two_view import fundamental_from_essential

        es = np.asarray(essentials, np.float64)
        if es.ndim == 2:
            es = es[None]
        if es.ndim != 3 or es.shape[1:] != (3, 3):
            raise InputError(f"essentials: expected [N, 3, 3], got shape {es.shape}")
        for name, k in (("K0", K0), ("K1", K1)):
            k = np.asarray(k)
            if k.shape != (3, 3) or not np.all(np.isfinite(k)) or abs(np.linalg.det(k)) < 1e-12:
                raise InputError(f"{name}: expected an invertible, finite 3x3 intrinsics matrix, "
                                 f"got {k.tolist()}")
        return fundamental_from_essential(es, np.asarray(K0, np.float64),
                                          np.asarray(K1, np.float64))

    @staticmethod
    def best(predictions: Any) -> BestHypothesis:
        """`ranking.best_hypothesis`: the smallest predicted max(e_t, e_R); NaN rows never win."""
        return best_hypothesis(predictions)
