"""Sizes of the PIE network, kept in one dataclass that is also written into the policy card (``card.model``).

Sizes that the card already fixes (observation size, history length H1, depth stack H2 and resolution, height-map
points) are taken from the card; the network-internal sizes below are the project's defaults (documented in
``policies/README.md``). This module does not import torch, so the card and the runner can read it on the robot.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from pie_deploy.errors import ConfigError
from pie_deploy.policy.card import NUM_ACTIONS, PolicyCard


@dataclass(frozen=True)
class PieConfig:
    """Every size of the PIE estimator and actor.

    Depth CNN: one conv layer per entry of ``cnn_channels`` (kernel ``cnn_kernels[i]``, stride 2, padding
    kernel // 2, ELU); each spatial cell of the last layer is one visual token, projected to ``d_model``.
    The proprio history (H1 x obs) is flattened through an MLP into ``proprio_tokens`` tokens. A shared
    pre-norm transformer encoder (``layers`` x ``heads``, feed-forward ``ff_dim``) runs over all tokens; its
    outputs are flattened, concatenated and fed to a one-layer GRU (``gru_hidden``) whose hidden state is an
    explicit graph input/output. Heads on the GRU output: v_hat (3), foot clearance (4), z_m (``z_m_dim``,
    decoded by an MLP to the height map), VAE mean/log-variance (``z_dim``; deployment uses the mean), and a
    decoder [v_hat, h_f, z_m, z] -> o_hat_{t+1}. Actor MLP over [o_t, v_hat, h_f, z_m, z] -> 12.
    """

    obs_dim: int = 45
    history: int = 10
    depth_stack: int = 2
    depth_height: int = 58
    depth_width: int = 87
    height_map_points: int = 187
    cnn_channels: list[int] = field(default_factory=lambda: [16, 32, 64, 64, 64])
    cnn_kernels: list[int] = field(default_factory=lambda: [5, 3, 3, 3, 3])
    d_model: int = 64
    heads: int = 4
    layers: int = 2
    ff_dim: int = 128
    proprio_hidden: list[int] = field(default_factory=lambda: [256, 128])
    proprio_tokens: int = 1
    gru_hidden: int = 256
    z_m_dim: int = 32
    z_dim: int = 16
    height_decoder_hidden: list[int] = field(default_factory=lambda: [128])
    obs_decoder_hidden: list[int] = field(default_factory=lambda: [128])
    actor_hidden: list[int] = field(default_factory=lambda: [256, 128, 64])
    num_actions: int = NUM_ACTIONS

    def __post_init__(self) -> None:
        if len(self.cnn_channels) != len(self.cnn_kernels) or not self.cnn_channels:
            raise ValueError("cnn_channels and cnn_kernels need the same, non-zero length")
        if self.d_model % self.heads:
            raise ValueError(f"d_model {self.d_model} is not divisible by heads {self.heads}")

    @property
    def token_grid(self) -> tuple[int, int]:
        """(rows, cols) of the last conv layer: one visual token per cell."""
        h, w = self.depth_height, self.depth_width
        for k in self.cnn_kernels:
            pad = k // 2
            h = (h + 2 * pad - k) // 2 + 1
            w = (w + 2 * pad - k) // 2 + 1
        return h, w

    @property
    def visual_tokens(self) -> int:
        rows, cols = self.token_grid
        return rows * cols

    @property
    def recurrent_shape(self) -> list[int]:
        """Shape of h_in / h_out: (layers=1, batch=1, gru_hidden), the ``nn.GRU`` convention."""
        return [1, 1, self.gru_hidden]

    @property
    def actor_input_dim(self) -> int:
        return self.obs_dim + 3 + 4 + self.z_m_dim + self.z_dim

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_card(cls, card: PolicyCard) -> PieConfig:
        """The config a card describes: card sizes plus the network sizes in ``card.model`` (defaults elsewhere)."""
        known = {f.name for f in dataclasses.fields(cls)}
        extra = sorted(set(card.model) - known)
        if extra:
            raise ConfigError(card.name, f"model.{extra[0]}", f"unknown network size (known: {', '.join(known)})")
        values = dict(card.model)
        values["obs_dim"] = card.obs_size
        values["history"] = card.observation.history_length
        if card.depth is not None:
            values.update(depth_stack=card.depth.stack, depth_height=card.depth.height, depth_width=card.depth.width)
        if card.height_map is not None:
            values["height_map_points"] = card.height_map.size
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:
            raise ConfigError(card.name, "model", str(exc)) from None
