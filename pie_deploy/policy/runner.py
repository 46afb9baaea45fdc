"""The policy runner: one ONNX policy, its card, onnxruntime, the recurrent state and the depth-feature cache.

``PolicyRunner.load(path)`` reads the file, takes the card embedded in its ``metadata_props`` (a YAML card given
beside it overrides or supplies it), checks the card against the graph and the robot's joint names, opens the
onnxruntime session(s) with one intra-op thread, and warms them up. Each refusal is one line
(`UserError` / `ConfigError`, exit code 2 from the CLI).

``step()`` runs one control period: proprio input (``card.proprio_input_shape``, float32), optional depth stack
(``card.depth.input_shape``, float32), returns the action (12, policy order, raw network output: scaling, clipping
and the stand offset are the controller's, from ``card.control``) and the estimates (keyed by
``card.ESTIMATE_NAMES``). The recurrent state is carried between calls and cleared by ``reset()``.

Depth-feature reuse: when the card names ``io.depth_features`` (every PIE file our exporter writes does), the file
is carved at load time into a depth part (``depth -> features``) and the rest; the depth part runs only when
``depth_changed`` is true, and its last output is reused in between. The results are those of the whole graph.
``prefetch_depth(stack)`` runs the depth part ahead, in a period before the step that will be given ``stack``
(the controller does it for the stack a delayed camera input will present next); that step then uses those
features when its depth equals the prefetched stack value for value, and runs the depth part itself otherwise.
``step()`` blocks for one inference (about a millisecond for the reference PIE on one core); no torch needed.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnx.helper
import onnx.utils
import onnxruntime as ort

from pie_deploy.config.profile import RobotProfile, load_profile
from pie_deploy.config.schema import read_yaml
from pie_deploy.errors import ConfigError, UserError, check_file
from pie_deploy.policy.bound_run import BoundRun
from pie_deploy.policy.card import METADATA_KEY, PolicyCard, card_from_dict, card_from_json, load_card_yaml
from pie_deploy.policy.card_check import check_card_against_graph, check_joint_names
from pie_deploy.policy.derive import check_resolved
from pie_deploy.policy.isaac_params import derive_for_file
from pie_deploy.policy.protocol import PolicyOutput
from pie_deploy.policy.two_stage import EncoderStage, split

__all__ = ["PolicyOutput", "PolicyRunner", "embedded_card_json", "read_onnx", "session_options"]




def read_onnx(path: str | Path) -> onnx.ModelProto:
    """Parse and check an ONNX file; a missing, truncated or non-ONNX file is one `UserError` line."""
    data = check_file(path, "policy file").read_bytes()
    try:
        model = onnx.load_model_from_string(data)
    except Exception:
        raise UserError(f"{path}: not an ONNX file (it does not parse: truncated, or another format)") from None
    if not model.graph.node or not model.graph.output or not model.opset_import:
        raise UserError(f"{path}: not an ONNX model (no graph inside: truncated, or another format)")
    try:
        onnx.checker.check_model(model)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"{path}: not a valid ONNX model ({first[:200]}; truncated?)") from None
    return model


def weights_sha256(model: onnx.ModelProto) -> str:
    """SHA-256 over the graph's weights: every initializer, sorted by name (name, element type, shape, bytes).
    Independent of the metadata (the card itself) and of how the file was serialised."""
    import hashlib

    from onnx import numpy_helper

    digest = hashlib.sha256()
    for init in sorted(model.graph.initializer, key=lambda t: t.name):
        array = numpy_helper.to_array(init)
        digest.update(f"{init.name}|{init.data_type}|{list(array.shape)}|".encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def check_weights(model: onnx.ModelProto, card: PolicyCard, path: str | Path) -> None:
    """Refuse, in one line, a file whose weights are not the ones its card names (``weights_sha256``)."""
    if card.weights_sha256 is not None and weights_sha256(model) != card.weights_sha256:
        raise UserError(
            f"{path}: the graph's weights do not match the card's weights_sha256 (the file was modified after "
            "export, or the card belongs to another file)"
        )


def embedded_card_json(model: onnx.ModelProto) -> str | None:
    for entry in model.metadata_props:
        if entry.key == METADATA_KEY:
            return entry.value
    return None


def resolve_card(model: onnx.ModelProto, path: str | Path, card_yaml: str | Path | None) -> tuple[PolicyCard, str]:
    """The card in effect and the name of its source: the embedded card, overridden/supplied by ``card_yaml``."""
    text = embedded_card_json(model)
    embedded = card_from_json(text, f"{path} (embedded card)") if text is not None else None
    # no card: one derived from Isaac Lab's params/env.yaml beside the file and/or mjlab's ONNX metadata
    derived = None
    if embedded is None:
        derived = derive_for_file(model, path, read_yaml(card_yaml) if card_yaml is not None else None)
    if derived is not None:
        data, what = derived
        source = str(card_yaml) if card_yaml is not None else f"{path} (card derived from {what})"
        check_resolved(data, source)
        return card_from_dict(data, source), source
    if card_yaml is not None:
        base = embedded.to_dict() if embedded is not None else None
        return load_card_yaml(card_yaml, base=base), str(card_yaml)
    if embedded is None:
        raise UserError(f"{path}: the file carries no policy card (metadata {METADATA_KEY!r}); give one with --card")
    return embedded, f"{path} (embedded card)"


def session_options(threads: int) -> ort.SessionOptions:
    """``threads`` intra-op threads (1 by default), sequential execution, all graph optimisations."""
    if threads < 1:
        raise UserError(f"threads must be >= 1, got {threads}")
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.log_severity_level = 3
    return options


def _session(model: onnx.ModelProto, options: ort.SessionOptions, source: str) -> ort.InferenceSession:
    try:
        return ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"{source}: onnxruntime cannot load the graph ({first[:200]})") from None


class PolicyRunner:
    """Runs one policy; see the module docstring. Build with `load`."""

    def __init__(
        self,
        model: onnx.ModelProto,
        card: PolicyCard,
        source: str,
        *,
        threads: int = 1,
        profile: RobotProfile | None = None,
        reuse_depth_features: bool = True,
        warmup_steps: int = 5,
    ) -> None:
        check_card_against_graph(card, model, source)
        profile = profile if profile is not None else load_profile()
        #: SDK index of each policy joint, in policy order.
        self.sdk_index: list[int] = check_joint_names(card, profile.joints.names, source)
        self.card = card
        self.source = source
        self.model = model
        io_spec = card.io
        self._proprio_name = io_spec.proprio
        self._proprio_shape = tuple(card.proprio_input_shape)
        self._depth_name = io_spec.depth
        self._depth_shape = tuple(card.depth.input_shape) if card.depth is not None else None
        self._rec_in = io_spec.recurrent_in
        self._rec_shape = tuple(io_spec.recurrent_shape)
        self._estimates = list(io_spec.estimates.items())
        self._out_names = [io_spec.action]
        if io_spec.recurrent_out is not None:
            self._out_names.append(io_spec.recurrent_out)
        self._c_in = io_spec.recurrent_c_in  # an LSTM's cell state, carried like h (output after h_out)
        if io_spec.recurrent_c_out is not None:
            self._out_names.append(io_spec.recurrent_c_out)
        self._est_offset = len(self._out_names)
        self._out_names += [graph_name for _, graph_name in self._estimates]
        # Graph outputs the observation feeds back (term sources), fetched after the estimates.
        self._fed = sorted({t.source for t in card.observation.terms if t.source is not None})
        self._fed_offset = len(self._out_names)
        self._out_names += [name for name in self._fed if name not in self._out_names[: self._fed_offset]]
        self._fed_index = [self._out_names.index(name) for name in self._fed]
        self._extra_shapes = {i.name: card.input_shape(i) for i in card.observation.extra_inputs}
        self._zero_extras = {name: np.zeros(shape, dtype=np.float32) for name, shape in self._extra_shapes.items()}

        options = session_options(threads)
        self._features_name = io_spec.depth_features if (reuse_depth_features and self._depth_name) else None
        self._encoder: EncoderStage | None = None
        if card.encoder is not None:  # two-stage vision: the encoder part runs on new frames only
            encoder, enc_outputs, actor, actor_out = split(model, card, self._out_names, source)
            latent = next(i for i in actor.graph.input if i.name == card.encoder.latent_in)
            shape = tuple(d.dim_value or 1 for d in latent.type.tensor_type.shape.dim)
            self._encoder = EncoderStage(_session(encoder, options, source), card, enc_outputs, shape)
            self._actor_out = actor_out
            self._actor_inputs = {i.name for i in actor.graph.input}
            self._depth_session = None
            self._session = _session(actor, options, source)
        elif self._features_name is not None:
            depth_part, rest = self._carve(model, source)
            self._depth_session: ort.InferenceSession | None = _session(depth_part, options, source)
            self._session = _session(rest, options, source)
        else:
            self._depth_session = None
            self._session = _session(model, options, source)
        # the per-period runs through IOBindings (the same floats as session.run, without its per-call cost); a
        # two-stage policy's actor runs on the outputs `_two_stage` asks for
        self._run = BoundRun(self._session, self._out_names) if self._encoder is None else None
        self._run_depth = None if self._depth_session is None else BoundRun(self._depth_session, [self._features_name])
        self._feeds: dict[str, np.ndarray] = {}
        self._h: np.ndarray | None = None
        self._c: np.ndarray | None = None
        self._features: np.ndarray | None = None
        self._last_depth: np.ndarray | None = None
        #: A prefetched depth stack (a copy) and its features (`prefetch_depth`), None when there is none.
        self._prefetched_depth = None if self._run_depth is None else np.zeros(self._depth_shape, dtype=np.float32)
        self._prefetched: np.ndarray | None = None
        self.reset()
        self.warm_up(warmup_steps)

    @classmethod
    def load(
        cls,
        path: str | Path,
        card_yaml: str | Path | None = None,
        threads: int = 1,
        *,
        profile: RobotProfile | None = None,
        reuse_depth_features: bool = True,
        warmup_steps: int = 5,
    ) -> PolicyRunner:
        """Load ``path`` with its embedded card (or ``card_yaml`` over / instead of it); refuse what does not fit."""
        model = read_onnx(path)
        card, source = resolve_card(model, path, card_yaml)
        check_weights(model, card, path)
        return cls(
            model,
            card,
            source,
            threads=threads,
            profile=profile,
            reuse_depth_features=reuse_depth_features,
            warmup_steps=warmup_steps,
        )

    def _carve(self, model: onnx.ModelProto, source: str) -> tuple[onnx.ModelProto, onnx.ModelProto]:
        io_spec = self.card.io
        inputs = [io_spec.proprio, *self._extra_shapes, io_spec.depth_features]
        inputs += [self._rec_in] if self._rec_in else []
        try:
            extractor = onnx.utils.Extractor(model)
            depth_part = extractor.extract_model([io_spec.depth], [io_spec.depth_features])
            rest = extractor.extract_model(inputs, self._out_names)
        except Exception as exc:
            raise ConfigError(source, "io.depth_features", f"cannot split the graph there ({exc})") from None
        rest_inputs = {i.name for i in rest.graph.input} - {i.name for i in rest.graph.initializer}
        if io_spec.depth in rest_inputs or any(n in {i.name for i in depth_part.graph.input} for n in inputs):
            raise ConfigError(source, "io.depth_features", "the tensor does not separate the depth input")
        return depth_part, rest

    # ---- episode -------------------------------------------------------------------------------------------

    def reset(self) -> None:
        """Start of an episode: zero recurrent state, forget cached depth features."""
        self._h = _zeroed(self._h, self._rec_shape) if self._rec_in else None
        if getattr(self, "_encoder", None) is not None:
            self._encoder.reset()  # type: ignore[union-attr]
        self._c = _zeroed(self._c, self._rec_shape) if self._c_in else None
        self._features = None
        self._last_depth = None
        self._prefetched = None

    def warm_up(self, steps: int) -> None:
        """Run ``steps`` zero-input steps (first-call allocation out of the control loop), then reset."""
        proprio = np.zeros(self._proprio_shape, dtype=np.float32)
        depth = np.zeros(self._depth_shape, dtype=np.float32) if self._depth_shape else None
        extras = {name: np.zeros(shape, dtype=np.float32) for name, shape in self._extra_shapes.items()}
        for _ in range(steps):
            self.step(proprio, depth, extras=extras or None)
            if depth is not None and self._run_depth is not None:
                self.prefetch_depth(depth)  # its binding too, out of the control loop
        self.reset()

    @property
    def uses_depth(self) -> bool:
        return self._depth_name is not None

    @property
    def prefetches_depth(self) -> bool:
        """Whether `prefetch_depth` computes anything: a one-stage graph carved at its depth features."""
        return self._run_depth is not None

    def prefetch_depth(self, depth: np.ndarray) -> bool:
        """Run the depth part on ``depth`` (float32 ``card.depth.input_shape``) now and keep its features for the
        next step given a new stack equal to it; False (nothing run) for a policy without a carved depth part.
        Blocks for one depth-part inference. The features are what that step would compute: the same session on
        the same values."""
        if not self.prefetches_depth or self._prefetched_depth is None:
            return False
        if depth.shape != self._depth_shape or depth.dtype != np.float32:
            raise ValueError(f"depth must be float32 {self._depth_shape}, got {depth.dtype} {depth.shape}")
        np.copyto(self._prefetched_depth, depth)
        self._prefetched = self._run_depth({self._depth_name: self._prefetched_depth})[0]
        return True

    @property
    def reuses_depth_features(self) -> bool:
        return self._features_name is not None

    def stages(self) -> dict[str, Any] | None:
        """A two-stage policy's parts as carved at load: each stage's graph inputs and outputs, and the latent's
        delay in control periods; None for a one-stage policy."""
        if self._encoder is None or self.card.encoder is None:
            return None
        parts = {"encoder": self._encoder.session, "actor": self._session}
        out: dict[str, Any] = {
            name: {"inputs": [i.name for i in s.get_inputs()], "outputs": [o.name for o in s.get_outputs()]}
            for name, s in parts.items()
        }
        out["latent_delay"] = self.card.encoder.latent_delay
        return out

    @property
    def two_stage(self) -> bool:
        """A two-stage policy (``card.encoder``): its encoder runs only on a step given a new depth frame."""
        return self._encoder is not None

    @property
    def recurrent_state(self) -> np.ndarray | None:
        """The state the next step starts from (``io.recurrent_shape``), None for a stateless policy."""
        return self._h

    # ---- one control period --------------------------------------------------------------------------------

    def step(
        self,
        proprio: np.ndarray,
        depth: np.ndarray | None = None,
        depth_changed: bool = True,
        extras: dict[str, np.ndarray] | None = None,
    ) -> PolicyOutput:
        """One inference. ``depth`` may be None when ``depth_changed`` is false (the last frame is reused);
        ``extras``: the card's further observation inputs (``observation.extra_inputs``) by name.

        Raises ValueError on a wrongly shaped or typed input (a programming error, not a user's).
        """
        start = time.perf_counter()
        if proprio.shape != self._proprio_shape or proprio.dtype != np.float32:
            raise ValueError(f"proprio must be float32 {self._proprio_shape}, got {proprio.dtype} {proprio.shape}")
        feeds = self._feeds
        feeds[self._proprio_name] = proprio
        if self._extra_shapes:
            if extras is None:  # a probe without the card's extra inputs (the contract stage): zeros
                extras = self._zero_extras
            if set(extras) != set(self._extra_shapes):
                have = sorted(extras or {})
                raise ValueError(f"the card's extra inputs are {sorted(self._extra_shapes)}, got {have}")
            feeds.update(extras)
        if self._depth_name is not None and self._encoder is None:
            self._feed_depth(feeds, depth, depth_changed)
        if self._rec_in is not None:
            feeds[self._rec_in] = self._h  # type: ignore[assignment]
        if self._c_in is not None:
            feeds[self._c_in] = self._c  # type: ignore[assignment]
        if self._encoder is not None:
            outputs = self._two_stage(feeds, proprio, extras, depth, depth_changed)
        else:
            assert self._run is not None
            outputs = self._run(feeds)
        # the state is copied into the array the last step fed (bound in place: no new binding every period)
        if self._rec_in is not None:
            self._h = _carried(self._h, outputs[1])
        if self._c_in is not None:
            self._c = _carried(self._c, outputs[2])
        offset = self._est_offset
        estimates = {name: outputs[offset + i].reshape(-1) for i, (name, _) in enumerate(self._estimates)}
        action = outputs[0].reshape(-1)
        fed = {name: outputs[i] for name, i in zip(self._fed, self._fed_index)} if self._fed else {}
        return PolicyOutput(action, estimates, time.perf_counter() - start, fed)

    def _two_stage(self, feeds: dict, proprio: np.ndarray, extras: dict | None, depth: np.ndarray | None,
                   depth_changed: bool) -> list:  # fmt: skip
        """The encoder (on a new frame) and the actor; returns the outputs in ``_out_names`` order."""
        enc = self.card.encoder
        assert self._encoder is not None and enc is not None
        # a new frame runs the encoder; so does the phase's first step on the stack it is given (the camera's frame
        # may have been taken during the stand-up, before the policy phase reset the encoder)
        fresh = depth if depth_changed or not self._encoder.started else None
        enc_proprio = None
        if enc.proprio is not None:
            enc_proprio = proprio if enc.proprio == self._proprio_name else (extras or self._zero_extras)[enc.proprio]
        feeds[enc.latent_in] = self._encoder.update(fresh, enc_proprio)
        actor_feeds = {k: v for k, v in feeds.items() if k in self._actor_inputs}
        values = dict(zip(self._actor_out, self._session.run(self._actor_out, actor_feeds)))
        values.update(self._encoder.fed)
        return [values.get(name, np.zeros((1, 1), dtype=np.float32)) for name in self._out_names]

    def _feed_depth(self, feeds: dict[str, np.ndarray], depth: np.ndarray | None, depth_changed: bool) -> None:
        fresh = depth_changed and depth is not None
        if depth_changed and depth is None:
            raise ValueError("depth_changed is true but no depth was given")
        if fresh:
            assert depth is not None
            if depth.shape != self._depth_shape or depth.dtype != np.float32:
                raise ValueError(f"depth must be float32 {self._depth_shape}, got {depth.dtype} {depth.shape}")
        if self._depth_session is not None:
            if fresh or self._features is None:
                if depth is None:
                    raise ValueError("no depth frame yet: the first step needs depth")
                assert self._run_depth is not None
                prefetched, self._prefetched = self._prefetched, None
                # equal values give the prefetch's features bit for bit; a stack that moved otherwise (a reset, a
                # frame taken before the prefetch ran) is computed here
                if prefetched is not None and fresh and np.array_equal(depth, self._prefetched_depth):
                    self._features = prefetched
                else:
                    self._features = self._run_depth({self._depth_name: depth})[0]
            feeds[self._features_name] = self._features  # type: ignore[index]
        else:
            if fresh:
                self._last_depth = depth
            if self._last_depth is None:
                raise ValueError("no depth frame yet: the first step needs depth")
            feeds[self._depth_name] = self._last_depth  # type: ignore[index]

    # ---- description ---------------------------------------------------------------------------------------

    def graph_inputs(self) -> list[tuple[str, list[Any], str]]:
        return _describe(self.model.graph.input, {i.name for i in self.model.graph.initializer})

    def graph_outputs(self) -> list[tuple[str, list[Any], str]]:
        return _describe(self.model.graph.output, set())

    def parameter_count(self) -> int:
        """Number of weights in the graph (initializers and constant tensors)."""
        total = sum(int(np.prod(t.dims)) if t.dims else 1 for t in self.model.graph.initializer)
        for node in self.model.graph.node:
            if node.op_type == "Constant":
                for attr in node.attribute:
                    if attr.t.dims:
                        total += int(np.prod(attr.t.dims))
        return total


def _zeroed(state: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
    """``state`` set to zeros where it has ``shape`` (float32), else a new zero array."""
    if state is None or state.shape != tuple(shape) or state.dtype != np.float32:
        return np.zeros(shape, dtype=np.float32)
    state.fill(0.0)
    return state


def _carried(state: np.ndarray | None, new: np.ndarray) -> np.ndarray:
    """``new`` written into ``state`` where their shapes and dtypes agree (the same array object fed again), else
    ``new`` itself."""
    if state is None or state.shape != new.shape or state.dtype != new.dtype:
        return new
    np.copyto(state, new)
    return state


def _describe(values: Any, skip: set[str]) -> list[tuple[str, list[Any], str]]:
    out = []
    for v in values:
        if v.name in skip:
            continue
        dims = [d.dim_value if d.HasField("dim_value") else (d.dim_param or "?") for d in v.type.tensor_type.shape.dim]
        out.append((v.name, dims, _dtype(v.type.tensor_type.elem_type)))
    return out


def _dtype(elem_type: int) -> str:
    """numpy name of an ONNX element type (``float32``, ``int64``...)."""
    try:
        return str(onnx.helper.tensor_dtype_to_np_dtype(elem_type))
    except Exception:
        return onnx.TensorProto.DataType.Name(elem_type).lower()
