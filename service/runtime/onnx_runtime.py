"""onnxruntime sessions of one model version: the only module that imports onnxruntime.

:class:`OnnxGraphs` creates one ``InferenceSession`` per graph of a :class:`ModelManifest`
(from the bytes whose sha256 the caller has checked, so the file cannot change between the
check and the load), compares each session's inputs and outputs with the manifest, and runs
graphs by name with feeds checked against the manifest's specs (names, float32, rank, fixed
widths, a consistent ``batch`` and ``context_batch`` in {1, batch}).

A missing onnxruntime raises :class:`~service.errors.DependencyMissing` naming the ``serve``
extra, on first use.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from service.errors import DependencyMissing, GraspServiceError, InvalidInput
from service.runtime.manifest import BATCH, CONTEXT_BATCH, GraphEntry, ModelManifest, TensorSpec
from service.typed import Float32Array

PROVIDERS = ("CPUExecutionProvider",)


class GraphLoadError(GraspServiceError):
    """A graph file does not load into onnxruntime or disagrees with its manifest entry.

    Attributes:
        file: The graph file at fault.
    """

    def __init__(self, message: str, *, file: str) -> None:
        super().__init__(f"{file}: {message}", field=file)
        self.file = file


def _ort() -> Any:
    try:
        import onnxruntime  # type: ignore[import-untyped]
    except ImportError as error:  # the serving image always has it; a dev install may not
        raise DependencyMissing(
            "onnxruntime is not installed: install ffhflow-service[serve]", field="onnxruntime"
        ) from error
    return onnxruntime


def onnxruntime_version() -> str:
    """The installed onnxruntime version."""
    return str(_ort().__version__)


def session_options(
    *, intra_op_threads: int, inter_op_threads: int, allow_spinning: bool = False
) -> Any:
    """``SessionOptions``: sequential execution, full graph optimisation, given thread counts.

    Arguments:
        intra_op_threads: Threads inside one operator (0 = onnxruntime's default, all cores).
        inter_op_threads: Threads across operators (only used by parallel execution, kept
            for completeness).
        allow_spinning: Let idle pool threads busy-wait for the next operator. Off by
            default: each session has its own pool, and spinning pools take the cores from
            the numpy stages (BPS, collision) that run between the graphs; measured in
            ``benchmarks/bench_pipeline.py``, spinning made those stages 2-5x slower.
    """
    ort = _ort()
    if intra_op_threads < 0 or inter_op_threads < 0:
        raise InvalidInput("thread counts must be >= 0", field="intra_op_threads")
    options = ort.SessionOptions()
    options.intra_op_num_threads = int(intra_op_threads)
    options.inter_op_num_threads = int(inter_op_threads)
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.log_severity_level = 3  # errors only: shape-inference warnings are noise here
    spin = "1" if allow_spinning else "0"
    options.add_session_config_entry("session.intra_op.allow_spinning", spin)
    options.add_session_config_entry("session.inter_op.allow_spinning", spin)
    return options


class OnnxGraphs:
    """The onnxruntime sessions of one model version.

    Arguments:
        directory: The version folder (``model_store/<name>/<version>``).
        manifest: Its validated manifest.
        intra_op_threads: onnxruntime intra-op threads per session (serving-conventions.md
            section 6: workers x intra-op threads <= cores).
        inter_op_threads: onnxruntime inter-op threads per session.
        graph_bytes: Optional already-read (and checksummed) file contents by file name;
            files not given are read from ``directory``.
        providers: Execution providers.
        allow_spinning: Busy-waiting pool threads (see :func:`session_options`).

    Raises:
        GraphLoadError: A graph does not load or its inputs / outputs differ from the manifest.
        DependencyMissing: onnxruntime is not installed.
    """

    def __init__(
        self,
        directory: str | Path,
        manifest: ModelManifest,
        *,
        intra_op_threads: int = 1,
        inter_op_threads: int = 1,
        graph_bytes: Mapping[str, bytes] | None = None,
        providers: tuple[str, ...] = PROVIDERS,
        allow_spinning: bool = False,
    ) -> None:
        ort = _ort()
        self.directory = Path(directory)
        self.manifest = manifest
        self.intra_op_threads = intra_op_threads
        self.inter_op_threads = inter_op_threads
        options = session_options(
            intra_op_threads=intra_op_threads,
            inter_op_threads=inter_op_threads,
            allow_spinning=allow_spinning,
        )
        self._sessions: dict[str, Any] = {}
        for name, entry in manifest.graphs.items():
            content = None if graph_bytes is None else graph_bytes.get(entry.file)
            try:
                if content is None:
                    content = (self.directory / entry.file).read_bytes()
                session = ort.InferenceSession(content, options, providers=list(providers))
            except Exception as error:  # onnxruntime raises its own untyped errors
                raise GraphLoadError(
                    f"does not load into onnxruntime ({type(error).__name__}: {error})",
                    file=entry.file,
                ) from error
            _check_session(session, entry)
            self._sessions[name] = session

    @property
    def names(self) -> tuple[str, ...]:
        """The graphs loaded."""
        return tuple(self._sessions)

    def __contains__(self, name: object) -> bool:
        return name in self._sessions

    def spec(self, name: str) -> GraphEntry:
        """The manifest entry of graph ``name``."""
        return self.manifest.graphs[name]

    def run(self, name: str, feeds: Mapping[str, np.ndarray]) -> dict[str, Float32Array]:
        """Run graph ``name`` on ``feeds`` (input name -> float32 array).

        Returns:
            Output name -> array, in the manifest's output order.

        Raises:
            KeyError: No such graph.
            InvalidInput: Feeds that do not match the manifest (names the ``graph.input``).
        """
        if name not in self._sessions:
            raise KeyError(f"graph {name!r} is not part of this model ({list(self._sessions)})")
        entry = self.manifest.graphs[name]
        checked = check_feeds(name, entry, feeds)
        outputs = self._sessions[name].run([o.name for o in entry.outputs], checked)
        return {o.name: np.asarray(value) for o, value in zip(entry.outputs, outputs, strict=True)}

    def warm_up(self, batch: int = 100) -> None:
        """Run every graph once at ``batch`` rows (broadcast context) so that onnxruntime
        allocates its buffers before the first request.

        Inputs are deterministic and modest (BPS-like distances, unit normal noise); outputs
        are discarded.
        """
        rng = np.random.default_rng(0)
        for name, entry in self.manifest.graphs.items():
            feeds: dict[str, np.ndarray] = {}
            for spec in entry.inputs:
                shape = [
                    batch if d == BATCH else 1 if d == CONTEXT_BATCH else int(d) for d in spec.shape
                ]
                value = rng.standard_normal(shape, dtype=np.float32)
                if spec.name == "bps":  # distances are positive, ~0.1 m
                    value = (0.1 + 0.05 * np.abs(value)).astype(np.float32)
                feeds[spec.name] = value
            self.run(name, feeds)


def _check_session(session: Any, entry: GraphEntry) -> None:
    """Compare the session's input and output names and ranks with the manifest."""
    for kind, got, want in (
        ("inputs", session.get_inputs(), entry.inputs),
        ("outputs", session.get_outputs(), entry.outputs),
    ):
        got_names = [node.name for node in got]
        want_names = [spec.name for spec in want]
        if sorted(got_names) != sorted(want_names):
            raise GraphLoadError(
                f"{kind} {got_names} differ from the manifest's {want_names}", file=entry.file
            )
        by_name = {node.name: node for node in got}
        for spec in want:
            node = by_name[spec.name]
            if len(node.shape) != len(spec.shape):
                raise GraphLoadError(
                    f"{spec.name} has rank {len(node.shape)}, the manifest says {len(spec.shape)}",
                    file=entry.file,
                )
            for dim_got, dim_want in zip(node.shape, spec.shape, strict=True):
                if isinstance(dim_want, int) and isinstance(dim_got, int) and dim_got != dim_want:
                    raise GraphLoadError(
                        f"{spec.name} has shape {node.shape}, the manifest says {list(spec.shape)}",
                        file=entry.file,
                    )
            if node.type != "tensor(float)":
                raise GraphLoadError(f"{spec.name} is {node.type}, not float32", file=entry.file)


def check_feeds(
    graph: str, entry: GraphEntry, feeds: Mapping[str, np.ndarray]
) -> dict[str, Float32Array]:
    """Validate ``feeds`` against a graph's input specs; returns contiguous float32 arrays.

    ``batch`` dimensions must agree across inputs; a ``context_batch`` dimension is 1 or the
    batch. Fixed dimensions must match exactly.

    Raises:
        InvalidInput: Missing or extra inputs, wrong dtype, rank or size (field
            ``<graph>.<input>``).
    """
    want = {spec.name for spec in entry.inputs}
    if set(feeds) != want:
        raise InvalidInput(
            f"{graph}: expected inputs {sorted(want)}, got {sorted(feeds)}", field=graph
        )
    batch: int | None = None
    checked: dict[str, Float32Array] = {}
    context: list[tuple[TensorSpec, int]] = []
    for spec in entry.inputs:
        field = f"{graph}.{spec.name}"
        array = feeds[spec.name]
        if not isinstance(array, np.ndarray) or array.dtype != np.float32:
            raise InvalidInput(f"{field}: expected a float32 array", field=field)
        if array.ndim != len(spec.shape):
            raise InvalidInput(
                f"{field}: expected {len(spec.shape)} dimensions {list(spec.shape)}, "
                f"got shape {array.shape}",
                field=field,
            )
        for axis, (dim, size) in enumerate(zip(spec.shape, array.shape, strict=True)):
            if isinstance(dim, int) and size != dim:
                raise InvalidInput(
                    f"{field}: axis {axis} must be {dim}, got shape {array.shape}", field=field
                )
            if dim == BATCH:
                if batch is not None and size != batch:
                    raise InvalidInput(
                        f"{field}: batch {size} differs from the other inputs' {batch}",
                        field=field,
                    )
                batch = size
            if dim == CONTEXT_BATCH:
                context.append((spec, size))
        checked[spec.name] = np.ascontiguousarray(array)
    for spec, size in context:
        if size != 1 and batch is not None and size != batch:
            field = f"{graph}.{spec.name}"
            raise InvalidInput(
                f"{field}: {size} rows; expected 1 (broadcast) or the batch {batch}", field=field
            )
    return checked
