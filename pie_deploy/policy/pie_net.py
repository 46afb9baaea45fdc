"""The PIE estimator and actor (paper: "PIE: Parkour with Implicit-Explicit Learning"), in torch.

One control step, batch first (deployment batch is 1):

    depth [B, H2, H, W] --DepthEncoder--> visual tokens [B, N, d_model]           (runs only when depth changes)
    proprio_history [B, H1, obs] --ProprioEncoder--> proprio tokens [B, P, d_model]
    TokenEncoder (shared transformer) over [proprio tokens, visual tokens] -> flattened -> GRU(h_in) -> g, h_out
    heads(g): v_hat [B,3], foot_clearance [B,4], z_m -> height_map [B, points], z mean (z_logvar in training)
    next_obs = decoder([v_hat, foot_clearance, z_m, z])            (o_hat_{t+1}, the VAE reconstruction target)
    action = actor([o_t, v_hat, foot_clearance, z_m, z])           o_t is the newest row of the proprio history

The history is oldest first (card ``observation.history_order``), so o_t is ``proprio_history[:, -1]``.

State-dict layout (what ``pie-deploy export`` loads; see `STATE_DICT_LAYOUT` and
`pie_deploy.policy.export.adapt_state_dict` for other training code's names): ``depth.*``, ``proprio.*``,
``encoder.*``, ``gru.{weight_ih_l0, weight_hh_l0, bias_ih_l0, bias_hh_l0}`` (the ``nn.GRU`` names and gate
order r, z, n, so a GRU trained with ``nn.GRU`` loads as is), ``heads.*``, ``height_decoder.*``,
``obs_decoder.*``, ``actor.*``.
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn

from pie_deploy.policy.net_config import PieConfig

#: Top-level state-dict prefixes of `PieModel` and what they hold.
STATE_DICT_LAYOUT = {
    "depth": "DepthEncoder: conv stack (convs.{i}) and the per-token projection (proj)",
    "proprio": "ProprioEncoder: MLP over the flattened history (mlp.{i})",
    "encoder": "TokenEncoder: positional embedding (pos), pre-norm layers (layers.{i}.*), final norm",
    "gru": "GRU, nn.GRU names: weight_ih_l0 [3H, in], weight_hh_l0 [3H, H], bias_ih_l0, bias_hh_l0 (r, z, n)",
    "heads": "Linear heads on the GRU output: v_hat, foot_clearance, z_m, z_mean, z_logvar",
    "height_decoder": "MLP z_m -> height map",
    "obs_decoder": "MLP [v_hat, foot_clearance, z_m, z] -> o_hat_{t+1}",
    "actor": "MLP [o_t, v_hat, foot_clearance, z_m, z] -> action",
}


def mlp(sizes: list[int], activate_last: bool = False) -> nn.Sequential:
    """Linear layers with ELU between them (and after the last one when ``activate_last``)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or activate_last:
            layers.append(nn.ELU())
    return nn.Sequential(*layers)


class DepthEncoder(nn.Module):
    """[B, H2, H, W] depth stack -> [B, N, d_model] visual tokens (one per cell of the last conv layer)."""

    def __init__(self, cfg: PieConfig) -> None:
        super().__init__()
        convs: list[nn.Module] = []
        channels = cfg.depth_stack
        for out, k in zip(cfg.cnn_channels, cfg.cnn_kernels):
            convs += [nn.Conv2d(channels, out, k, stride=2, padding=k // 2), nn.ELU()]
            channels = out
        self.convs = nn.Sequential(*convs)
        self.proj = nn.Linear(channels, cfg.d_model)

    def forward(self, depth: torch.Tensor) -> torch.Tensor:
        x = self.convs(depth)  # [B, C, rows, cols]
        x = x.flatten(2).transpose(1, 2)  # [B, N, C], row-major cells
        return self.proj(x)

    def forward_inference(self, depth: torch.Tensor) -> torch.Tensor:
        """`forward` without autograd (under ``torch.inference_mode``: the training rollout), each ELU evaluated in
        place as max(x, 0) + (exp(min(x, 0)) - 1): on the CPU about twice as fast as torch's ELU kernel, whose
        first layer alone took 9 ms on 102 stacks on one thread; equal to it within 1e-7 (``exp - 1`` for ``expm1``)."""
        x = depth
        for layer in self.convs:
            if isinstance(layer, nn.ELU):
                negative = torch.clamp_max(x, 0.0).exp_().sub_(1.0)
                x = x.clamp_min_(0.0).add_(negative)
            else:
                x = layer(x)
        return self.proj(x.flatten(2).transpose(1, 2))


class ProprioEncoder(nn.Module):
    """[B, H1, obs] history -> [B, P, d_model] proprio tokens."""

    def __init__(self, cfg: PieConfig) -> None:
        super().__init__()
        self.tokens = cfg.proprio_tokens
        self.d_model = cfg.d_model
        sizes = [cfg.history * cfg.obs_dim, *cfg.proprio_hidden, cfg.proprio_tokens * cfg.d_model]
        self.mlp = mlp(sizes)

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        return self.mlp(history.flatten(1)).reshape(history.shape[0], self.tokens, self.d_model)


class EncoderLayer(nn.Module):
    """Pre-norm transformer layer with plain matmul attention (exports to basic ONNX ops)."""

    def __init__(self, d_model: int, heads: int, ff_dim: int) -> None:
        super().__init__()
        self.heads = heads
        self.head_dim = d_model // heads
        self.norm1 = nn.LayerNorm(d_model)
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.out = nn.Linear(d_model, d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.ff = nn.Sequential(nn.Linear(d_model, ff_dim), nn.GELU(), nn.Linear(ff_dim, d_model))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(self.norm1(x)).reshape(b, n, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)
        attn = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(self.head_dim), dim=-1)
        x = x + self.out((attn @ v).transpose(1, 2).reshape(b, n, d))
        return x + self.ff(self.norm2(x))


class TokenEncoder(nn.Module):
    """Shared transformer over [proprio tokens, visual tokens] with a learned positional embedding."""

    def __init__(self, cfg: PieConfig) -> None:
        super().__init__()
        self.pos = nn.Parameter(torch.zeros(1, cfg.proprio_tokens + cfg.visual_tokens, cfg.d_model))
        nn.init.normal_(self.pos, std=0.02)
        self.layers = nn.ModuleList(EncoderLayer(cfg.d_model, cfg.heads, cfg.ff_dim) for _ in range(cfg.layers))
        self.norm = nn.LayerNorm(cfg.d_model)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        x = tokens + self.pos
        for layer in self.layers:
            x = layer(x)
        return self.norm(x)


class GRU(nn.Module):
    """One-layer GRU, one step per call, hidden state explicit; parameters named and laid out as ``nn.GRU``."""

    def __init__(self, input_size: int, hidden: int) -> None:
        super().__init__()
        self.hidden = hidden
        bound = 1.0 / math.sqrt(hidden)
        self.weight_ih_l0 = nn.Parameter(torch.empty(3 * hidden, input_size).uniform_(-bound, bound))
        self.weight_hh_l0 = nn.Parameter(torch.empty(3 * hidden, hidden).uniform_(-bound, bound))
        self.bias_ih_l0 = nn.Parameter(torch.empty(3 * hidden).uniform_(-bound, bound))
        self.bias_hh_l0 = nn.Parameter(torch.empty(3 * hidden).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, h_in: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x [B, in], h_in [1, B, H] -> (output [B, H], h_out [1, B, H])."""
        h = h_in[0]  # (taken before the input's gates: the exported graph's node order, `policies/pie_reference.onnx`)
        out = self.recur(self.input_gates(x), h)
        return out, out.unsqueeze(0)

    def input_gates(self, x: torch.Tensor) -> torch.Tensor:
        """x [..., in] -> the input's gate pre-activations [..., 3H]: independent of the state, so training computes
        them for a whole sequence in one product and runs only `recur` step by step."""
        return x @ self.weight_ih_l0.T + self.bias_ih_l0

    def recur(self, gi: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """One step from the input's gate pre-activations gi [B, 3H] (`input_gates`) and the state h [B, H] -> the
        new state [B, H] (also the output)."""
        gh = h @ self.weight_hh_l0.T + self.bias_hh_l0
        i_r, i_z, i_n = gi.chunk(3, dim=1)
        h_r, h_z, h_n = gh.chunk(3, dim=1)
        r = torch.sigmoid(i_r + h_r)
        z = torch.sigmoid(i_z + h_z)
        n = torch.tanh(i_n + r * h_n)
        return (1 - z) * n + z * h


class Heads(nn.Module):
    def __init__(self, cfg: PieConfig) -> None:
        super().__init__()
        self.v_hat = nn.Linear(cfg.gru_hidden, 3)
        self.foot_clearance = nn.Linear(cfg.gru_hidden, 4)
        self.z_m = nn.Linear(cfg.gru_hidden, cfg.z_m_dim)
        self.z_mean = nn.Linear(cfg.gru_hidden, cfg.z_dim)
        self.z_logvar = nn.Linear(cfg.gru_hidden, cfg.z_dim)


class PieModel(nn.Module):
    """The deployed PIE network: (proprio_history, depth, h_in) -> `OUTPUTS`.

    `visual_tokens` (depth CNN) and `core` (everything after it) are the two parts the exporter
    writes, so the runner can skip the CNN between depth frames.
    """

    OUTPUTS = ("action", "h_out", "v_hat", "foot_clearance", "height_map", "next_obs", "z")

    def __init__(self, cfg: PieConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.depth = DepthEncoder(cfg)
        self.proprio = ProprioEncoder(cfg)
        self.encoder = TokenEncoder(cfg)
        tokens = cfg.proprio_tokens + cfg.visual_tokens
        self.gru = GRU(tokens * cfg.d_model, cfg.gru_hidden)
        self.heads = Heads(cfg)
        self.height_decoder = mlp([cfg.z_m_dim, *cfg.height_decoder_hidden, cfg.height_map_points])
        self.obs_decoder = mlp([3 + 4 + cfg.z_m_dim + cfg.z_dim, *cfg.obs_decoder_hidden, cfg.obs_dim])
        self.actor = mlp([cfg.actor_input_dim, *cfg.actor_hidden, cfg.num_actions])

    def visual_tokens(self, depth: torch.Tensor) -> torch.Tensor:
        return self.depth(depth)

    def features(self, proprio_history: torch.Tensor, visual_tokens: torch.Tensor) -> torch.Tensor:
        """proprio_history [B, H, obs], visual_tokens [B, T, d] -> the shared transformer's tokens, flattened
        [B, (P + T) * d]: the GRU's input. Independent of the recurrent state (training batches a sequence's steps)."""
        tokens = torch.cat([self.proprio(proprio_history), visual_tokens], dim=1)
        return self.encoder(tokens).flatten(1)

    def readout(self, g: torch.Tensor) -> dict[str, torch.Tensor]:
        """The estimator's outputs from the GRU's output g [B, gru_hidden], including the VAE ``z_logvar``."""
        v_hat = self.heads.v_hat(g)
        foot = self.heads.foot_clearance(g)
        z_m = self.heads.z_m(g)
        z = self.heads.z_mean(g)
        next_obs = self.obs_decoder(torch.cat([v_hat, foot, z_m, z], dim=1))
        return {
            "v_hat": v_hat,
            "foot_clearance": foot,
            "z_m": z_m,
            "height_map": self.height_decoder(z_m),
            "z": z,
            "z_logvar": self.heads.z_logvar(g),
            "next_obs": next_obs,
        }

    def estimate(
        self, proprio_history: torch.Tensor, visual_tokens: torch.Tensor, h_in: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """All estimator outputs and ``h_out``, including the VAE ``z_logvar`` (training needs it; export drops it)."""
        g, h_out = self.gru(self.features(proprio_history, visual_tokens), h_in)
        return {"h_out": h_out, **self.readout(g)}

    def act(self, o_t: torch.Tensor, est: dict[str, torch.Tensor]) -> torch.Tensor:
        """The actor: o_t [B, obs] and the estimates (`readout`) -> actions [B, 12]."""
        return self.actor(torch.cat([o_t, est["v_hat"], est["foot_clearance"], est["z_m"], est["z"]], dim=1))

    def core(
        self, proprio_history: torch.Tensor, visual_tokens: torch.Tensor, h_in: torch.Tensor
    ) -> tuple[torch.Tensor, ...]:
        """(proprio_history, visual_tokens, h_in) -> the tensors of `OUTPUTS`, in that order."""
        est = self.estimate(proprio_history, visual_tokens, h_in)
        action = self.act(proprio_history[:, -1], est)
        return action, est["h_out"], est["v_hat"], est["foot_clearance"], est["height_map"], est["next_obs"], est["z"]

    def forward(
        self, proprio_history: torch.Tensor, depth: torch.Tensor, h_in: torch.Tensor
    ) -> tuple[torch.Tensor, ...]:
        return self.core(proprio_history, self.visual_tokens(depth), h_in)


class BlindMLP(nn.Module):
    """A blind policy: obs [B, obs_dim * history] -> actions [B, 12] (the vendor Lite3 shape for history 1)."""

    def __init__(self, input_dim: int, hidden: list[int], num_actions: int = 12) -> None:
        super().__init__()
        self.actor = mlp([input_dim, *hidden, num_actions])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(obs.flatten(1))
