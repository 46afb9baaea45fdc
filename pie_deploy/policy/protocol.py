"""What the controller needs from a policy, as a typed contract: `Policy` (the onnxruntime `PolicyRunner`
implements it; tests and benchmarks pass their own) and the `PolicyOutput` of one step. A policy may also offer
``prefetches_depth`` and ``prefetch_depth(depth)`` (`PolicyRunner` does): the controller then hands it, in a period
after a frame was taken, the stack the next frame will present. No torch, no onnxruntime here: a reader sees the
whole interface in one file."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from pie_deploy.policy.card import PolicyCard


@dataclass
class PolicyOutput:
    """One step's result.

    ``action``: (12,) float32 in policy order (``card.joint_names``), the raw network output (before the card's
    clip and scale). ``estimates``: estimate name (``card.io.estimates``, e.g. ``v_hat`` (3,) m/s in the base frame,
    ``foot_clearance`` (4,) m, ``height_map`` (187,) m) -> 1-D float32 array. ``latency_s``: wall time of the call (s).
    ``outputs``: the graph outputs the card feeds back into the next observation (``source`` of its terms), by name.
    Every array is this step's own (a later step never writes into it): callers keep them without copying.
    """

    action: np.ndarray
    estimates: dict[str, np.ndarray]
    latency_s: float
    outputs: dict[str, np.ndarray] = field(default_factory=dict)


@runtime_checkable
class Policy(Protocol):
    """A policy the controller can run, one call per control period (``card.control.period_s``)."""

    @property
    def card(self) -> PolicyCard:
        """The contract the policy was trained under: observation layout, gains, action scale, depth spec."""
        ...

    @property
    def uses_depth(self) -> bool:
        """Whether `step` takes the depth stack (then the controller needs a depth camera)."""
        ...

    def reset(self) -> None:
        """Start of an episode: zero the recurrent state and forget cached depth features."""
        ...

    def step(self, proprio: np.ndarray, depth: np.ndarray | None = None, depth_changed: bool = True) -> PolicyOutput:
        """One inference. ``proprio``: float32 ``card.proprio_input_shape`` (the main observation input; a policy
        whose card names ``observation.extra_inputs`` also takes ``extras``, name -> float32 array, as a keyword);
        ``depth``: float32 ``(1, H2, H, W)`` network input, or None when ``depth_changed`` is false and the last
        frame's features are reused. Blocks for the inference only (well under a millisecond on the robot)."""
        ...
