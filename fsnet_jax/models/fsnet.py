"""FSNet: images + fundamental-matrix hypotheses -> predicted (translation, rotation) errors.

Two phases, as in the paper: `encode` runs once per pair (extractor and the shared attention layers,
plus the per-pair projections of the epipolar layer) and `score` runs per batch of hypotheses on the
cached pair features. Use them through `Module.apply(..., method=...)`; `fsnet_jax.scoring` wraps
them in jit-compiled, chunked functions.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections

from fsnet_jax.config import DOWN_FACTOR, validate_model_config
from fsnet_jax.models.backbone import ResNetFPN
from fsnet_jax.models.epipolar_attention import (
    EpipolarContext,
    attend,
    attention_logits,
    make_context,
)
from fsnet_jax.models.epipolar_sampling import (
    bilinear_taps,
    epipolar_line_samples,
    query_grid,
)
from fsnet_jax.models.error_regressor import PoseErrorRegressor
from fsnet_jax.models.layers import WINOGRAD_FILTERS
from fsnet_jax.models.transformer import EncoderLayer, run_shared_layers


class PairFeatures(NamedTuple):
    """What `encode` caches for a pair (leading batch axis B when encoded in a batch).

    Attributes:
      feat_a, feat_b: [B, h, w, C] features after the shared attention layers.
      ctx_ab: epipolar context for queries of A attending to B (see `EpipolarContext`).
      ctx_ba: the same with the images swapped.
    """

    feat_a: jnp.ndarray
    feat_b: jnp.ndarray
    ctx_ab: EpipolarContext
    ctx_ba: EpipolarContext


class HypothesisTaps(NamedTuple):
    """Bilinear taps of the epipolar samples of N hypotheses.

    Attributes:
      idx_ab, w_ab: [N, Q, D, 4] taps in B's map of the lines of A's queries (flat indices into
        the map; weights, zero off the map).
      idx_ba, w_ba: the same in A's map for B's queries.
      finite: [N] bool, False for hypotheses that are not finite (their outputs are NaN).
    """

    idx_ab: jnp.ndarray
    w_ab: jnp.ndarray
    idx_ba: jnp.ndarray
    w_ba: jnp.ndarray
    finite: jnp.ndarray


class Geometry(NamedTuple):
    """Crop offsets and resize factors of both images (official convention), [2] each or [B, 2].

    disp: (x, y) offset of the square crop, original pixels. scale: network pixels per original
    pixel (network size / crop side).
    """

    disp_a: jnp.ndarray
    scale_a: jnp.ndarray
    disp_b: jnp.ndarray
    scale_b: jnp.ndarray


def _dtype(name: str) -> Any:
    return {"float32": jnp.float32, "bfloat16": jnp.bfloat16}[name]


class FSNet(nn.Module):
    """The Fundamental Scoring Network; build with `FSNet.from_config(config)`."""

    image_size: int = 256
    initial_dim: int = 128
    block_dims: tuple[int, ...] = (128, 196, 256, 256)
    d_model: int = 128
    num_heads: int = 8
    layer_names: tuple[str, ...] = ("self", "cross") * 3 + ("self", "cross-epi")
    attention: str = "linear"
    num_samples: int = 45
    sample_spacing: float = 8.0
    query_step: int = 2
    regressor_dim: int = 512
    batch_norm_eps: float = 1e-5
    layer_norm_eps: float = 1e-5
    attention_eps: float = 1e-6
    dtype: str = "float32"
    score_maps: bool = True
    winograd: bool = False

    @classmethod
    def from_config(cls, config: ml_collections.ConfigDict, score_maps: bool = True,
                    winograd: bool = False) -> FSNet:
        """The module for a model config (`fsnet_jax.config.official_model_config` fields).

        `score_maps` chooses how the epipolar logits are computed (same numbers either way):
        per-pair score maps (fastest for scoring many hypotheses per pair, Q x P x H floats per
        pair and direction) or gathered keys (less memory, e.g. training with many pairs per batch).
        `winograd` computes the extractor's float32 3x3 stride-1 convolutions with half the
        multiplies (`layers.conv3x3_winograd_rows`; the same parameters, float32 rounding a few
        times larger): faster with XLA's own CPU convolutions, where `FSNetScorer` chooses it.
        (The regressor's keep the direct convolution: there Winograd measured no clear gain,
        1.02x [0.98, 1.06] per hypothesis, for a second of compilation.)
        """
        validate_model_config(config)
        names = ({f.name for f in dataclasses.fields(cls)}
                 - {"parent", "name", "score_maps", "winograd"})
        kwargs = {k: (tuple(config[k]) if isinstance(config[k], (list, tuple)) else config[k])
                  for k in names}
        return cls(**kwargs, score_maps=score_maps, winograd=winograd)

    @property
    def map_size(self) -> int:
        return self.image_size // DOWN_FACTOR

    def setup(self) -> None:
        dt = _dtype(self.dtype)
        self.extractor = ResNetFPN(self.initial_dim, self.block_dims, self.d_model,
                                   self.batch_norm_eps, dt, self.winograd)
        self.layers = [
            EncoderLayer(self.d_model, self.num_heads, self.attention, self.layer_norm_eps,
                         self.attention_eps, dt)
            for _ in self.layer_names
        ]
        self.rel_err = PoseErrorRegressor(self.regressor_dim, self.batch_norm_eps, dt)

    # ----------------------------------------------------------------------------------------
    # Per pair.

    def encode(self, image_a: jnp.ndarray, image_b: jnp.ndarray, train: bool = False
               ) -> PairFeatures:
        """Per-pair features.

        Args:
          image_a, image_b: [B, S, S, 3] preprocessed images (ImageNet-normalised RGB, NHWC).
        Returns:
          `PairFeatures` with leading axis B.
        """
        b = image_a.shape[0]
        feats = self.extractor(jnp.concatenate([image_a, image_b], axis=0), train)
        _, h, w, c = feats.shape
        fa, fb = feats[:b].reshape(b, h * w, c), feats[b:].reshape(b, h * w, c)
        fa, fb = run_shared_layers(self.layers, self.layer_names, fa, fb)
        fa, fb = fa.reshape(b, h, w, c), fb.reshape(b, h, w, c)
        return PairFeatures(fa, fb, self._context(fa, fb), self._context(fb, fa))

    def _context(self, feat_q: jnp.ndarray, feat_kv: jnp.ndarray) -> EpipolarContext:
        epi = self.layers[-1]
        b, h, w, c = feat_q.shape
        s = self.query_step
        queries = feat_q[:, ::s, ::s][:, : h // s, : w // s].reshape(b, -1, c)
        flat_kv = feat_kv.reshape(b, h * w, c)
        q = epi.split_heads(epi.q_proj(queries))
        keys = epi.split_heads(epi.k_proj(flat_kv))
        values = epi.v_proj(flat_kv)
        query_mlp = epi.mlp_0.x_part(queries)
        return jax.vmap(make_context, in_axes=(0, 0, 0, 0, 0, None))(
            queries, q, keys, values, query_mlp, self.score_maps)

    # ----------------------------------------------------------------------------------------
    # Per hypothesis.

    def sampling_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of `epipolar_sampling.hypothesis_positions` for this model."""
        # The official spacing is 8 network pixels at 256 input and scales with the input size.
        return dict(map_size=self.map_size, query_step=self.query_step,
                    num_samples=self.num_samples,
                    spacing_net=self.sample_spacing * self.image_size / 256.0)

    def hypothesis_samples(self, fundamentals: jnp.ndarray, geometry: Geometry,
                           pair_axis: int | None = None
                           ) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
        """Epipolar sampling positions of every hypothesis, both directions.

        The per-hypothesis code is written for ONE hypothesis and `jax.vmap`-ed over the batch.

        Args:
          fundamentals: [N, 3, 3] in original pixels (x_B^T F x_A = 0); any scale or sign.
          geometry: `Geometry` with [2] entries, or [N, 2] with `pair_axis=0`.
        Returns:
          (in_b, in_a, finite): [N, Q, D, 2] positions in B's and A's feature maps (feature-map
          pixels), and [N] bool, False for hypotheses that are not finite (outputs NaN).
        """
        norm = jnp.sqrt(jnp.sum(fundamentals.astype(jnp.float32) ** 2, axis=(1, 2)))
        finite = jnp.isfinite(norm) & (norm > 0)
        # A hypothesis that is not finite is replaced by a harmless one so that it cannot poison
        # shared reductions; its output is NaN. The scale of F does not matter: normalise it.
        safe = jnp.where(finite[:, None, None],
                         fundamentals / jnp.where(finite, norm, 1.0)[:, None, None],
                         jnp.eye(3, dtype=jnp.float32))
        kwargs = self.sampling_kwargs()

        def one(fundamental: jnp.ndarray, geo: Geometry):
            return hypothesis_positions(fundamental, geo, **kwargs)

        in_b, in_a = jax.vmap(one, in_axes=(0, pair_axis))(safe, geometry)
        return in_b, in_a, finite

    def hypothesis_taps(self, fundamentals: jnp.ndarray, geometry: Geometry,
                        pair_axis: int | None = None) -> HypothesisTaps:
        """Bilinear taps of every hypothesis' epipolar samples (see `hypothesis_samples`).

        Returns:
          `HypothesisTaps` with leading axis N.
        """
        in_b, in_a, finite = self.hypothesis_samples(fundamentals, geometry, pair_axis)
        hw = (self.map_size, self.map_size)
        return HypothesisTaps(*bilinear_taps(in_b, hw), *bilinear_taps(in_a, hw), finite)

    def epipolar_messages(self, pair: PairFeatures, taps: HypothesisTaps,
                          pair_axis: int | None = None) -> tuple[jnp.ndarray, jnp.ndarray]:
        """Attention messages ([N, Q, C] each, for A's and B's queries) in pure JAX.

        `fsnet_jax.runtime.epipolar_kernel` computes the same on a CPU host, much faster.
        """
        def one(p: PairFeatures, i_ab, w_ab, i_ba, w_ba):
            return attend(p.ctx_ab, i_ab, w_ab), attend(p.ctx_ba, i_ba, w_ba)

        return jax.vmap(one, in_axes=(pair_axis, 0, 0, 0, 0))(
            pair, taps.idx_ab, taps.w_ab, taps.idx_ba, taps.w_ba)

    def epipolar_attention(self, pair: PairFeatures, fundamentals: jnp.ndarray,
                           geometry: Geometry, pair_axis: int | None = None
                           ) -> dict[str, jnp.ndarray]:
        """The epipolar layer's logits and where its samples lie, for auxiliary losses.

        Args:
          pair, fundamentals, geometry, pair_axis: as in `score`.
        Returns:
          {"logits_ab", "logits_ba": [N, Q, D, H] query-key logits of A's queries over their
          samples in B and of B's in A; "samples_in_b", "samples_in_a": [N, Q, D, 2] the
          samples' (x, y) feature-map pixels; "query_cells": [Q] int32 flat index y * W + x of
          each query in its own map}.
        """
        in_b, in_a, _ = self.hypothesis_samples(fundamentals, geometry, pair_axis)
        hw = (self.map_size, self.map_size)
        (idx_ab, w_ab), (idx_ba, w_ba) = bilinear_taps(in_b, hw), bilinear_taps(in_a, hw)

        def one(p: PairFeatures, i_ab, wt_ab, i_ba, wt_ba):
            return attention_logits(p.ctx_ab, i_ab, wt_ab), attention_logits(p.ctx_ba, i_ba, wt_ba)

        logits_ab, logits_ba = jax.vmap(one, in_axes=(pair_axis, 0, 0, 0, 0))(
            pair, idx_ab, w_ab, idx_ba, w_ba)
        grid = query_grid(self.map_size, self.query_step)
        cells = (grid[:, 1] * self.map_size + grid[:, 0]).astype("int32")
        return {"logits_ab": logits_ab, "logits_ba": logits_ba, "samples_in_b": in_b,
                "samples_in_a": in_a, "query_cells": jnp.asarray(cells)}

    def epipolar_outputs(self, pair: PairFeatures, msg_a: jnp.ndarray, msg_b: jnp.ndarray,
                         pair_axis: int | None = None, update_rows: int | None = None
                         ) -> tuple[jnp.ndarray, jnp.ndarray]:
        """Outputs of the epipolar cross-attention layer from its attention messages.

        `update_rows` as in `head`.

        Returns:
          [N, g, g, C] for A's and B's query grids (g = map side / query_step).
        """
        both = self._epipolar_outputs_stacked(pair, msg_a, msg_b, pair_axis, update_rows)
        n = msg_a.shape[0]
        return both[:n], both[n:]

    def _epipolar_outputs_stacked(self, pair: PairFeatures, msg_a: jnp.ndarray,
                                  msg_b: jnp.ndarray, pair_axis: int | None,
                                  update_rows: int | None = None) -> jnp.ndarray:
        # Both directions in one update, [2N, g, g, C] with A's first: one matmul per step
        # instead of two, and the regressor's input without a concatenation (1.2x faster on the
        # CPU, BENCHMARKS.md issue 13; the same arithmetic per row).
        dt = _dtype(self.dtype)
        epi = self.layers[-1]
        ca, cb = pair.ctx_ab, pair.ctx_ba
        queries = jnp.stack([ca.queries, cb.queries]).astype(dt)
        query_mlp = jnp.stack([ca.query_mlp, cb.query_mlp])
        messages = jnp.stack([msg_a, msg_b]).astype(dt)
        (n, q, c), g = msg_a.shape, self.map_size // self.query_step
        rows = min(update_rows or q, q)
        if update_rows is not None and pair_axis is None and q % rows == 0:
            # The update is a chain of row-wise steps (matmuls, ReLU, LayerNorms): computed on
            # `rows` queries of one hypothesis at a time, its [rows, 2C] intermediates stay in
            # the CPU's cache instead of making a trip to memory per step.
            t = q // rows
            queries = queries.reshape(2, t, rows, c)
            query_mlp = query_mlp.reshape(2, t, rows, -1)
            messages = messages.reshape(2 * n * t, rows, c)

            def tile(i: jnp.ndarray) -> jnp.ndarray:  # direction d, tile j of a hypothesis
                d, j = i // (n * t), i % t
                return epi.update(queries[d, j], messages[i], query_mlp[d, j])

            out = jax.lax.map(tile, jnp.arange(2 * n * t))
        else:
            if pair_axis is None:  # the pair's queries broadcast over the hypotheses
                queries, query_mlp = queries[:, None], query_mlp[:, None]
            out = epi.update(queries, messages, query_mlp)
        return out.reshape(2 * n, g, g, self.d_model)

    def head(self, pair: PairFeatures, msg_a: jnp.ndarray, msg_b: jnp.ndarray,
             finite: jnp.ndarray, train: bool = False, pair_axis: int | None = None,
             update_rows: int | None = None) -> jnp.ndarray:
        """Epipolar layer update + pose-error regressor.

        Args:
          pair: as in `score`.
          msg_a, msg_b: [N, Q, C] attention messages.
          finite: [N] bool; False rows come out NaN.
          update_rows: compute the epipolar layer's update on this many queries (at most all of
            one hypothesis' queries) at a time (`jax.lax.map`, where it divides the number of
            queries; `pair_axis` None): the same arithmetic per row, faster on the CPU
            (BENCHMARKS.md, issue 13); on accelerators leave it None.
        Returns:
          [N, 2] float32 (translation error, rotation error), degrees.
        """
        err = self.rel_err(
            self._epipolar_outputs_stacked(pair, msg_a, msg_b, pair_axis, update_rows), train)
        return jnp.where(finite[:, None], err, jnp.nan)

    def score(self, pair: PairFeatures, fundamentals: jnp.ndarray, geometry: Geometry,
              train: bool = False, pair_axis: int | None = None) -> jnp.ndarray:
        """Predicted errors of a batch of hypotheses (pure JAX; any backend; differentiable).

        Args:
          pair: `PairFeatures`; without a batch axis when `pair_axis` is None (all hypotheses on
            one pair), else with the pair axis 0 matching the hypotheses (one hypothesis per pair,
            as in training).
          fundamentals: [N, 3, 3] in original pixels (x_B^T F x_A = 0); any scale or sign.
          geometry: `Geometry`, [2] entries (or [N, 2] with `pair_axis=0`).
        Returns:
          [N, 2] float32 (translation error, rotation error), degrees; NaN rows for hypotheses that
          are not finite.
        """
        taps = self.hypothesis_taps(fundamentals, geometry, pair_axis)
        msg_a, msg_b = self.epipolar_messages(pair, taps, pair_axis)
        return self.head(pair, msg_a, msg_b, taps.finite, train, pair_axis)

    def __call__(self, image_a: jnp.ndarray, image_b: jnp.ndarray, fundamentals: jnp.ndarray,
                 geometry: Geometry, train: bool = False, return_pair: bool = False
                 ) -> jnp.ndarray | tuple[jnp.ndarray, PairFeatures]:
        """Training-style forward: B pairs, k >= 1 hypotheses each (the paper: k = 1).

        Args:
          image_a, image_b: [B, S, S, 3]; fundamentals: [B * k, 3, 3], pair-major (hypotheses
            j * k ... j * k + k - 1 belong to pair j); geometry: [B * k, 2] entries, likewise.
          return_pair: also return the pairs' `PairFeatures` (leading axis B), for auxiliary
            losses on the intermediate features (`training.loss_terms`).
        Returns:
          [B * k, 2] (translation error, rotation error), degrees; with `return_pair`, (that,
          PairFeatures).
        """
        encoded = pair = self.encode(image_a, image_b, train)
        b, n = image_a.shape[0], fundamentals.shape[0]
        if n != b:
            if n % b:
                raise ValueError(f"fundamentals: expected a multiple of the {b} pairs, got {n}")
            # Each pair is encoded once and its features shared by its k hypotheses.
            pair = jax.tree.map(lambda x: jnp.repeat(x, n // b, axis=0), pair)
        pred = self.score(pair, fundamentals, geometry, train, pair_axis=0)
        return (pred, encoded) if return_pair else pred


def hypothesis_positions(fundamental: jnp.ndarray, geometry: Geometry, *, map_size: int,
                         query_step: int, num_samples: int, spacing_net: float
                         ) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Sampling positions in B (lines F x_A) and in A (lines F^T x_B), [Q, D, 2] each.

    `spacing_net` is the step between samples in network-input pixels; it is converted to original
    pixels of the sampled image with that image's scale.
    """
    grid = jnp.asarray(query_grid(map_size, query_step))
    hw = (map_size, map_size)
    ga, gb = geometry.scale_a / DOWN_FACTOR, geometry.scale_b / DOWN_FACTOR
    in_b = epipolar_line_samples(fundamental, grid, geometry.disp_a, ga, geometry.disp_b, gb, hw,
                                 num_samples, spacing_net / geometry.scale_b[0])
    in_a = epipolar_line_samples(fundamental.T, grid, geometry.disp_b, gb, geometry.disp_a, ga, hw,
                                 num_samples, spacing_net / geometry.scale_a[0])
    return in_b, in_a


def with_winograd_filters(model: FSNet, variables: dict[str, Any]) -> dict[str, Any]:
    """`variables` plus the transformed kernels of the extractor's Winograd convolutions
    (`layers.winograd_filters`, collection `layers.WINOGRAD_FILTERS`), for applying `model`
    with the same parameters many times: without them every call recomputes them from the
    kernels (small [6, 3] x [3, 9 Cin Cout] products and their transposes, which XLA's CPU
    dots run slowly), and the pair encoding's XLA program took 1.03-1.06x as long on a 2-core
    CPU (BENCHMARKS.md, "CPU scoring speed against 3483a9b"). They are derived data: recompute them
    whenever the parameters change. `variables` unchanged where `model` uses no Winograd
    convolution.
    """
    if not model.winograd:
        return variables
    computed = _winograd_filter_program(model)(variables)
    return {**variables, WINOGRAD_FILTERS: computed} if computed else variables


@functools.lru_cache(maxsize=16)
def _winograd_filter_program(model: FSNet):
    """The jitted computation of `with_winograd_filters`, compiled once per architecture."""
    s = model.image_size

    def filters(variables: dict[str, Any]) -> dict[str, Any]:
        # Only the filters are returned, so XLA removes the convolutions themselves; the
        # extractor's own code decides which convolutions have filters (`layers.Conv2d`).
        _, extra = model.apply(variables, jnp.zeros((1, s, s, 3), jnp.float32),
                               method=lambda m, x: m.extractor(x), mutable=[WINOGRAD_FILTERS])
        return extra.get(WINOGRAD_FILTERS, {})

    return jax.jit(filters)
