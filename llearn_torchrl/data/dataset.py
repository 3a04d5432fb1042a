r"""Robot logs for fitting DeLaN offline: the dataset format (version 1), derivative estimation, splits, rollouts.

One row per sample. A sample is what eq. (4) relates, :math:`D(q)\ddot q + C(q, \dot q)\dot q + G(q) = \tau`:

===================  =============  =========  ====================================================================
field                shape          required   meaning
===================  =============  =========  ====================================================================
``episode``          ``[N]``        yes        integer id of the recorded trajectory the sample belongs to
``t``                ``[N]``        yes        time in seconds (strictly increasing within an episode)
``q``                ``[N, n]``     yes        generalised coordinates
``qdot``             ``[N, n]``     no         generalised velocities (estimated from ``q`` when absent)
``tau``              ``[N, n]``     yes        generalised force applied at the sample (the force held until the next)
``qddot``            ``[N, n]``     no         measured accelerations (estimated by :func:`estimate_derivatives`)
``inertial_force``   ``[N, n]``     no         ground truth :math:`D(q)\ddot q` (evaluation only)
``coriolis_force``   ``[N, n]``     no         ground truth :math:`C(q, \dot q)\dot q` (evaluation only)
``gravity_force``    ``[N, n]``     no         ground truth :math:`G(q)` (evaluation only)
``mass_matrix``      ``[N, n, n]``  no         ground truth :math:`D(q)` (evaluation only)
``episode_names``    ``[E]``        no         one name per episode, in increasing order of the episode ids
``metadata``         JSON object    no         free-form facts (``coordinate_names``, ``angular``, ``control_dt``, ...)
``format_version``   scalar         no         :data:`FORMAT_VERSION`; files without it are read as version 1
===================  =============  =========  ====================================================================

Two file layouts carry the same content (see ``docs/data.md``):

* ``.npz``: one array per field (``metadata`` as a JSON string);
* ``.csv``: columns ``episode, t, q_0..q_{n-1}, qdot_0.., tau_0..`` (then ``qddot_0..``, ``inertial_force_0..``,
  ``coriolis_force_0..``, ``gravity_force_0..``, ``mass_matrix_i_j`` when present), preceded by optional
  ``# key: json`` comment lines for ``format_version``, ``episode_names`` and ``metadata``.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from llearn_torchrl.systems import LagrangianSystem

FORMAT_VERSION = 1

# name -> (trailing shape, meaning); "n" is the number of coordinates, taken from q
_VECTOR_FIELDS = {
    "q": "generalised coordinates",
    "qdot": "generalised velocities",
    "tau": "applied generalised forces",
    "qddot": "accelerations",
    "inertial_force": "ground-truth inertial forces D(q) qddot",
    "coriolis_force": "ground-truth Coriolis forces C(q, qdot) qdot",
    "gravity_force": "ground-truth gravity forces G(q)",
}
GROUND_TRUTH_FIELDS = ("inertial_force", "coriolis_force", "gravity_force", "mass_matrix")
REQUIRED_FIELDS = ("episode", "t", "q", "tau")
ARRAY_FIELDS = ("episode", "t", *_VECTOR_FIELDS, "mass_matrix", "episode_names")
_FILE_FIELDS = (*ARRAY_FIELDS, "metadata", "format_version")


@dataclasses.dataclass(kw_only=True, eq=False)
class RobotDataset:
    """A robot's logged samples in the version-1 format (see the module docstring for every field).

    The arrays are converted on construction (``episode`` to int64, the rest to float64) and validated: shapes,
    finite values, strictly increasing time within each episode, one unique name per episode. Rows of an episode
    need not be contiguous; their order in the arrays is their time order.

    Examples:
        >>> import numpy as np
        >>> data = RobotDataset(episode=np.array([0, 0, 1]), t=np.array([0.0, 0.1, 0.0]), q=np.zeros((3, 2)),
        ...                     tau=np.ones((3, 2)), episode_names=np.array(["swing", "hold"]))
        >>> len(data), data.n_dof, data.episode_ids.tolist(), data.name_of(1)
        (3, 2, [0, 1], 'hold')
        >>> RobotDataset(episode=np.array([0, 0]), t=np.array([0.1, 0.0]), q=np.zeros((2, 1)),
        ...              tau=np.zeros((2, 1)))  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: dataset: episode 0: 't' is not strictly increasing at row 1 (t = 0 after 0.1); sort each ...
    """

    episode: np.ndarray
    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    qdot: np.ndarray | None = None
    qddot: np.ndarray | None = None
    inertial_force: np.ndarray | None = None
    coriolis_force: np.ndarray | None = None
    gravity_force: np.ndarray | None = None
    mass_matrix: np.ndarray | None = None
    episode_names: np.ndarray | None = None
    metadata: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        _validate(self, "dataset")

    # ------------------------------------------------------------- views
    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def n_dof(self) -> int:
        """Number of generalised coordinates ``n``."""
        return int(self.q.shape[1])

    @property
    def episode_ids(self) -> np.ndarray:
        """The distinct episode ids, increasing."""
        return np.unique(self.episode)

    @property
    def has_ground_truth(self) -> bool:
        """Whether the three force terms of eq. (4) are given (for the decomposition metrics)."""
        return all(getattr(self, k) is not None for k in ("inertial_force", "coriolis_force", "gravity_force"))

    def name_of(self, episode_id: int) -> str:
        """The name of episode ``episode_id`` (its id as a string when the dataset has no names)."""
        ids = self.episode_ids
        pos = int(np.searchsorted(ids, episode_id))
        if pos >= len(ids) or ids[pos] != episode_id:
            raise KeyError(f"dataset: no episode {episode_id!r}; the ids are {_describe_ids(ids)}.")
        return str(episode_id) if self.episode_names is None else str(self.episode_names[pos])

    def episodes(self) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(episode id, row indices in time order)`` for each episode, ids increasing."""
        order = np.argsort(self.episode, kind="stable")
        ids, starts = np.unique(self.episode[order], return_index=True)
        yield from zip(ids.tolist(), np.split(order, starts[1:]))

    def fields(self) -> dict[str, np.ndarray]:
        """The per-sample arrays that are present (everything but ``episode_names`` and ``metadata``)."""
        return {k: getattr(self, k) for k in ARRAY_FIELDS[:-1] if getattr(self, k) is not None}

    def select(self, rows: np.ndarray) -> RobotDataset:
        """The samples at ``rows`` (indices or a boolean mask), keeping the names of the episodes left.

        Examples:
            >>> import numpy as np
            >>> data = RobotDataset(episode=np.array([3, 3, 5]), t=np.array([0.0, 0.1, 0.0]), q=np.zeros((3, 1)),
            ...                     tau=np.zeros((3, 1)), episode_names=np.array(["a", "b"]))
            >>> data.select(data.episode == 5).episode_names.tolist()
            ['b']
        """
        arrays = {k: v[rows] for k, v in self.fields().items()}
        names = None
        if self.episode_names is not None:
            keep = np.isin(self.episode_ids, arrays["episode"])
            names = self.episode_names[keep]
        return RobotDataset(**arrays, episode_names=names, metadata=dict(self.metadata))

    def select_episodes(self, ids: Iterable[int]) -> RobotDataset:
        """The samples of the episodes ``ids``."""
        return self.select(np.isin(self.episode, np.asarray(list(ids), dtype=np.int64)))

    def replace(self, **changes) -> RobotDataset:
        """A copy with some fields replaced (validated again)."""
        return dataclasses.replace(self, **changes)

    def as_tensordict(self, dtype: torch.dtype = torch.float32) -> TensorDict:
        """The per-sample arrays as a ``TensorDict`` of batch size ``[N]`` (same key names; ``episode`` int64).

        Examples:
            >>> import numpy as np
            >>> data = RobotDataset(episode=np.zeros(4, int), t=np.arange(4.0), q=np.zeros((4, 2)), tau=np.zeros((4, 2)))
            >>> data.as_tensordict()["tau"].shape
            torch.Size([4, 2])
        """
        out = {k: torch.as_tensor(v, dtype=torch.int64 if k == "episode" else dtype) for k, v in self.fields().items()}
        return TensorDict(out, batch_size=[len(self)])


# ---------------------------------------------------------------- validation
def _describe_ids(ids: np.ndarray) -> str:
    ids = ids.tolist()
    return str(ids) if len(ids) <= 12 else f"{ids[:5]} ... {ids[-5:]} ({len(ids)} episodes)"


def _validate(data: RobotDataset, where: str) -> None:
    """Convert the arrays in place and check them; every error names the field and the shape expected."""
    for name in REQUIRED_FIELDS:
        if getattr(data, name) is None:
            raise ValueError(f"{where}: missing required field {name!r}.")
    episode = np.asarray(data.episode)
    if episode.ndim != 1:
        raise ValueError(f"{where}: field 'episode' has shape {episode.shape}, expected [N] (one id per sample).")
    if episode.dtype.kind == "f":
        if not np.isfinite(episode).all() or (episode != np.round(episode)).any():
            raise ValueError(f"{where}: field 'episode' must hold integer ids, got non-integer values.")
    elif episode.dtype.kind not in "iu":
        raise ValueError(f"{where}: field 'episode' must hold integer ids, got dtype {episode.dtype}.")
    data.episode = episode.astype(np.int64)
    N = episode.shape[0]
    if N == 0:
        raise ValueError(f"{where}: no samples (field 'episode' is empty).")
    q = np.asarray(data.q)
    if q.ndim != 2 or q.shape[0] != N or q.shape[1] < 1:
        raise ValueError(
            f"{where}: field 'q' has shape {q.shape}, expected [N, n] = ({N}, n) (N = {N} samples from 'episode'; "
            "one coordinate is [N, 1], not [N])."
        )
    n = q.shape[1]
    expected = {"t": (N,), **{k: (N, n) for k in _VECTOR_FIELDS}, "mass_matrix": (N, n, n)}
    for name, shape in expected.items():
        value = getattr(data, name)
        if value is None:
            continue
        value = np.asarray(value)
        if value.shape != shape:
            what = _VECTOR_FIELDS.get(name, "time in seconds" if name == "t" else "ground-truth mass matrices D(q)")
            layout = {1: "[N]", 2: "[N, n]", 3: "[N, n, n]"}[len(shape)]
            raise ValueError(
                f"{where}: field {name!r} ({what}) has shape {value.shape}, expected {layout} = {shape} "
                f"(N = {N} samples from 'episode', n = {n} coordinates from 'q')."
            )
        if value.dtype.kind not in "fiub":
            raise ValueError(f"{where}: field {name!r} must be numeric, got dtype {value.dtype}.")
        value = value.astype(np.float64)
        bad = ~np.isfinite(value.reshape(N, -1)).all(-1)
        if bad.any():
            row = int(np.argmax(bad))
            raise ValueError(
                f"{where}: field {name!r} has {int(bad.sum())} samples with NaN or Inf values (first at row {row}, "
                f"episode {int(data.episode[row])}); drop or repair those samples."
            )
        setattr(data, name, value)
    ids = np.unique(data.episode)
    if data.episode_names is not None:
        names = np.asarray(data.episode_names)
        if names.shape != (len(ids),):
            raise ValueError(
                f"{where}: field 'episode_names' has shape {names.shape}, expected [E] = ({len(ids)},) "
                "(one name per distinct episode id, in increasing order of the ids)."
            )
        names = names.astype(str)
        if len(set(names.tolist())) != len(names):
            raise ValueError(f"{where}: field 'episode_names' has duplicate names; each episode needs its own.")
        data.episode_names = names
    if not isinstance(data.metadata, dict):
        raise ValueError(f"{where}: 'metadata' must be a dict (a JSON object), got {type(data.metadata).__name__}.")
    order = np.argsort(data.episode, kind="stable")
    same = data.episode[order][1:] == data.episode[order][:-1]
    bad = same & (np.diff(data.t[order]) <= 0)
    if bad.any():
        k = int(np.argmax(bad))
        row, prev = int(order[k + 1]), int(order[k])
        ep = int(data.episode[row])
        label = f"episode {ep}" + ("" if data.episode_names is None else f" ({data.name_of(ep)!r})")
        raise ValueError(
            f"{where}: {label}: 't' is not strictly increasing at row {row} (t = {data.t[row]:.6g} after "
            f"{data.t[prev]:.6g}); sort each episode's samples by time (duplicate time stamps are not allowed)."
        )


# ----------------------------------------------------------------- file I/O
def save_dataset(dataset: RobotDataset, path: str | os.PathLike) -> Path:
    """Write ``dataset`` to ``path``; the suffix picks the layout (``.npz`` or ``.csv``). Returns the path.

    Examples:
        >>> import tempfile, numpy as np
        >>> data = RobotDataset(episode=np.zeros(3, int), t=np.arange(3.0), q=np.zeros((3, 1)), tau=np.ones((3, 1)))
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     back = load_dataset(save_dataset(data, f"{tmp}/log.csv"))
        >>> back.tau.ravel().tolist()
        [1.0, 1.0, 1.0]
    """
    path = Path(path)
    suffix = _suffix(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".npz":
        arrays = dict(dataset.fields())
        if dataset.episode_names is not None:
            arrays["episode_names"] = dataset.episode_names
        with open(path, "wb") as f:  # a file object: np.savez would otherwise append .npz to other names
            np.savez(f, **arrays, metadata=np.array(json.dumps(dataset.metadata)),
                     format_version=np.array(FORMAT_VERSION))
        return path
    columns, blocks = [], []
    for name, value in dataset.fields().items():
        if value.ndim == 1:
            columns.append(name)
            blocks.append(value.reshape(-1, 1))
        elif name == "mass_matrix":
            n = dataset.n_dof
            columns += [f"mass_matrix_{i}_{j}" for i in range(n) for j in range(n)]
            blocks.append(value.reshape(len(dataset), n * n))
        else:
            columns += [f"{name}_{i}" for i in range(value.shape[1])]
            blocks.append(value)
    header = [f"format_version: {FORMAT_VERSION}"]
    if dataset.episode_names is not None:
        header.append(f"episode_names: {json.dumps(dataset.episode_names.tolist())}")
    if dataset.metadata:
        header.append(f"metadata: {json.dumps(dataset.metadata)}")
    with open(path, "w") as f:  # 17 significant digits: the floats read back exactly
        f.write("".join(f"# {line}\n" for line in header) + ",".join(columns) + "\n")
        np.savetxt(f, np.concatenate([b.astype(np.float64) for b in blocks], 1), fmt="%.17g", delimiter=",")
    return path


def load_dataset(path: str | os.PathLike) -> RobotDataset:
    """Read and validate a dataset file (``.npz`` or ``.csv``, by suffix).

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: an unknown suffix or format version, a missing or misshaped field (the message names it and the
            shape expected), non-finite values, or time not increasing within an episode.
    """
    path = Path(path)
    suffix = _suffix(path)
    if not path.is_file():
        raise FileNotFoundError(f"No dataset at {str(path)!r}: expected a .npz or .csv file (see docs/data.md).")
    where = f"dataset {str(path)!r}"
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as f:
            raw = {k: f[k] for k in f.files}
        unknown = sorted(set(raw) - set(_FILE_FIELDS))
        if unknown:
            raise ValueError(f"{where}: unknown field(s) {unknown}; expected some of {list(_FILE_FIELDS)}.")
        version = raw.pop("format_version", np.array(FORMAT_VERSION))
        metadata = raw.pop("metadata", None)
        metadata = {} if metadata is None else _json(str(metadata), "metadata", where)
    else:
        raw, header = _read_csv(path, where)
        version = header.get("format_version", FORMAT_VERSION)
        metadata = header.get("metadata", {})
        if "episode_names" in header:
            raw["episode_names"] = np.asarray(header["episode_names"], dtype=str)
    _check_version(version, where)
    missing = [k for k in REQUIRED_FIELDS if k not in raw]
    if missing:
        hint = " (CSV columns q_0..q_{n-1}, tau_0..)" if suffix == ".csv" else ""
        raise ValueError(f"{where}: missing required field(s) {missing}{hint}; required: {list(REQUIRED_FIELDS)}.")
    try:
        return RobotDataset(**raw, metadata=metadata)
    except ValueError as err:
        raise ValueError(str(err).replace("dataset:", f"{where}:", 1)) from None


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".csv"):
        raise ValueError(f"Unknown dataset format {path.suffix!r} for {str(path)!r}: expected a .npz or .csv file.")
    return suffix


def _check_version(version, where: str) -> None:
    try:
        version = int(np.asarray(version))
    except (TypeError, ValueError):
        raise ValueError(f"{where}: format_version must be an integer, got {version!r}.") from None
    if version != FORMAT_VERSION:
        raise ValueError(f"{where}: format_version {version} is not supported; this version reads {FORMAT_VERSION}.")


def _json(text: str, key: str, where: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{where}: {key!r} is not valid JSON ({err}).") from None


def _read_csv(path: Path, where: str) -> tuple[dict[str, np.ndarray], dict]:
    """The CSV's columns grouped into fields, and its ``# key: json`` header lines."""
    lines = path.read_text().splitlines()
    header, start = {}, 0
    while start < len(lines) and (lines[start].startswith("#") or not lines[start].strip()):
        line = lines[start].lstrip("#").strip()
        if ":" in line:
            key, value = line.split(":", 1)
            if key.strip() in ("format_version", "episode_names", "metadata"):
                header[key.strip()] = _json(value, key.strip(), where)
        start += 1
    if start >= len(lines):
        raise ValueError(f"{where}: no column header line (expected 'episode,t,q_0,...').")
    columns = [c.strip() for c in lines[start].split(",")]
    rows = [line for line in lines[start + 1:] if line.strip()]
    if not rows:
        raise ValueError(f"{where}: no samples below the column header.")
    try:
        table = np.loadtxt(rows, delimiter=",", ndmin=2, dtype=np.float64)
    except ValueError as err:
        raise ValueError(f"{where}: could not read the samples as numbers ({err}).") from None
    if table.shape[1] != len(columns):
        raise ValueError(f"{where}: {len(columns)} column names but {table.shape[1]} values per row.")
    groups: dict[str, dict] = {}
    for c, name in enumerate(columns):
        if name in ("episode", "t"):
            groups[name] = {(): c}
            continue
        m = re.fullmatch(r"mass_matrix_(\d+)_(\d+)", name) or re.fullmatch(r"(.+?)_(\d+)", name)
        field = "mass_matrix" if name.startswith("mass_matrix_") else (m.group(1) if m else None)
        if m is None or field not in (*_VECTOR_FIELDS, "mass_matrix"):
            raise ValueError(
                f"{where}: unknown column {name!r}; expected episode, t, and <field>_<i> for the fields "
                f"{list(_VECTOR_FIELDS)} (mass_matrix_<i>_<j>)."
            )
        index = tuple(int(g) for g in m.groups()[-2:]) if field == "mass_matrix" else (int(m.group(2)),)
        groups.setdefault(field, {})[index] = c
    n = len(groups.get("q", {}))
    raw = {}
    for field, cols in groups.items():
        if field in ("episode", "t"):
            raw[field] = table[:, cols[()]]
            continue
        want = [(i, j) for i in range(n) for j in range(n)] if field == "mass_matrix" else [(i,) for i in range(n)]
        missing = [idx for idx in want if idx not in cols]
        extra = sorted(set(cols) - set(want))
        if missing or extra:
            names = [field + "".join(f"_{i}" for i in idx) for idx in (*missing[:1], *extra[:1], want[0], want[-1])]
            problem = f"missing column {names[0]}" if missing else f"unexpected column {names[0]}"
            raise ValueError(
                f"{where}: {problem}: expected {names[-2]}..{names[-1]} for n = {n} coordinates (the q_i columns)."
            )
        values = table[:, [cols[idx] for idx in want]]
        raw[field] = values.reshape(-1, n, n) if field == "mass_matrix" else values
    return raw, header


# ----------------------------------------------------------------- derivatives
def time_steps(dataset: RobotDataset, *, tolerance: float = 0.01) -> dict[int, float]:
    """Each episode's sampling period, checking it is uniform: every step within ``tolerance`` (relative) of the median.

    Savitzky-Golay filters assume uniform sampling; resample a jittery log first (or raise ``tolerance``).

    Examples:
        >>> import numpy as np
        >>> data = RobotDataset(episode=np.zeros(4, int), t=np.array([0.0, 0.1, 0.2, 0.35]), q=np.zeros((4, 1)),
        ...                     tau=np.zeros((4, 1)))
        >>> time_steps(data)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: episode 0: time steps range from 0.1 to 0.15 s, more than 1% from their median 0.1 s; ...
    """
    steps = {}
    for ep, rows in dataset.episodes():
        t = dataset.t[rows]
        if len(t) < 2:
            raise ValueError(f"episode {ep} ({dataset.name_of(ep)!r}) has a single sample: no time step.")
        dt = np.diff(t)
        median = float(np.median(dt))
        if np.abs(dt - median).max() > tolerance * median:
            raise ValueError(
                f"episode {ep}: time steps range from {dt.min():.6g} to {dt.max():.6g} s, more than {tolerance:.0%} "
                f"from their median {median:.6g} s; the derivative filter needs uniform sampling: resample the log "
                "or raise the tolerance."
            )
        steps[ep] = median
    return steps


def estimate_derivatives(dataset: RobotDataset, *, window: int = 9, polyorder: int = 4, smooth_velocities: bool = False,
                         time_tolerance: float = 0.01, trim: bool = False) -> RobotDataset:
    r"""Accelerations (and, if asked or absent, velocities) from Savitzky-Golay derivatives, per episode.

    Each sample's derivative is that of the degree-``polyorder`` polynomial fitted by least squares to the
    ``window`` samples centred on it (``scipy.signal.savgol_filter``, ``mode="interp"``: the first and last
    ``window // 2`` samples of an episode use the fit of the episode's first or last window). So
    :math:`\ddot q = \tfrac{d}{dt}\,\mathrm{SG}(\dot q)` when ``qdot`` is logged, or
    :math:`\dot q, \ddot q = \tfrac{d}{dt}, \tfrac{d^2}{dt^2}\,\mathrm{SG}(q)` (the same local fit) when it is not
    or when ``smooth_velocities=True`` (noisy velocity logs). With ``trim=True`` the first and last ``window // 2``
    samples of each episode, whose estimate comes from an off-centre fit (the largest errors), are dropped.

    The window trades noise for bias: it spans ``window * dt`` seconds, and a signal component of frequency
    :math:`f` is differentiated accurately while :math:`f \cdot \text{window} \cdot dt \ll 1`. A force held
    constant between samples (zero-order hold) makes the true acceleration jump at each sample; the centred
    estimate then sits between the two sides of the jump, so log the force at least as fast as it changes.

    Args:
        dataset: the log; ``t`` must be uniformly sampled within each episode (see :func:`time_steps`).
        window: samples per local fit (odd, ``> polyorder``, at most the length of the shortest episode).
        polyorder: degree of the local polynomial (``>= 2`` when differentiating ``q`` twice).
        smooth_velocities: re-estimate ``qdot`` from ``q`` even where it was logged.
        time_tolerance: allowed relative deviation of a time step from the episode's median step.

    Returns:
        A copy with ``qddot`` (replaced if it was there) and ``qdot`` where estimated; ``metadata["derivatives"]``
        records the settings.

    Examples:
        >>> import numpy as np
        >>> t = np.arange(200) * 0.01
        >>> data = RobotDataset(episode=np.zeros(200, int), t=t, q=np.sin(t)[:, None], tau=np.zeros((200, 1)))
        >>> est = estimate_derivatives(data, window=9, polyorder=3)
        >>> bool(np.abs(est.qdot[:, 0] - np.cos(t)).max() < 1e-4), bool(np.abs(est.qddot[:, 0] + np.sin(t)).max() < 1e-3)
        (True, True)
    """
    from scipy.signal import savgol_filter  # imported here: scipy.signal costs 0.7 s at import

    if window < 3 or window % 2 == 0:
        raise ValueError(f"estimate_derivatives: window must be an odd number of samples >= 3, got {window}.")
    from_q = smooth_velocities or dataset.qdot is None
    if not 1 <= polyorder < window or (from_q and polyorder < 2):
        need = "2 <= polyorder < window (q is differentiated twice)" if from_q else "1 <= polyorder < window"
        raise ValueError(f"estimate_derivatives: expected {need}, got polyorder={polyorder}, window={window}.")
    steps = time_steps(dataset, tolerance=time_tolerance)
    qdot = np.empty_like(dataset.q) if from_q else dataset.qdot
    qddot = np.empty_like(dataset.q)
    for ep, rows in dataset.episodes():
        if len(rows) < window:
            raise ValueError(
                f"estimate_derivatives: episode {ep} ({dataset.name_of(ep)!r}) has {len(rows)} samples, fewer than "
                f"window={window}; drop the episode or lower the window."
            )
        sg = {"window_length": window, "polyorder": polyorder, "delta": steps[ep], "axis": 0, "mode": "interp"}
        if from_q:
            qdot[rows] = savgol_filter(dataset.q[rows], deriv=1, **sg)
            qddot[rows] = savgol_filter(dataset.q[rows], deriv=2, **sg)
        else:
            qddot[rows] = savgol_filter(dataset.qdot[rows], deriv=1, **sg)
    settings = {"window": int(window), "polyorder": int(polyorder), "from": "q" if from_q else "qdot",
                "velocities_estimated": bool(from_q), "trim": bool(trim)}
    out = dataset.replace(qdot=qdot, qddot=qddot, metadata={**dataset.metadata, "derivatives": settings})
    if not trim:
        return out
    half = window // 2  # the samples without a centred window on both sides
    keep = np.concatenate([rows[half:len(rows) - half] for _, rows in dataset.episodes()])
    return out.select(np.sort(keep))


# ----------------------------------------------------------------- splits
def split_episodes(dataset: RobotDataset, test_episodes: Sequence[int | str] | int | str | None = None,
                   test_fraction: float = 0.2, seed: int = 0) -> tuple[RobotDataset, RobotDataset]:
    """Split by episode into ``(train, test)``: no trajectory contributes samples to both.

    Args:
        dataset: the log.
        test_episodes: the held-out episodes, as ids (ints) or names (strings, see ``episode_names``); ``None``
            draws ``round(test_fraction * E)`` of the ``E`` episodes (at least one) with ``seed``.
        test_fraction: share of the episodes held out when ``test_episodes`` is ``None``.
        seed: seed of that draw.

    Examples:
        >>> import numpy as np
        >>> data = RobotDataset(episode=np.repeat([0, 1, 2], 2), t=np.tile([0.0, 1.0], 3), q=np.zeros((6, 1)),
        ...                     tau=np.zeros((6, 1)), episode_names=np.array(["a", "b", "c"]))
        >>> train, test = split_episodes(data, test_episodes=["b"])
        >>> train.episode_ids.tolist(), test.episode_ids.tolist()
        ([0, 2], [1])
    """
    ids = dataset.episode_ids
    if test_episodes is None:
        if not 0 < test_fraction < 1:
            raise ValueError(f"split_episodes: test_fraction must be in (0, 1), got {test_fraction}.")
        if len(ids) < 2:
            raise ValueError(f"split_episodes: the dataset has {len(ids)} episode; a split by episode needs at least 2.")
        k = min(max(1, round(test_fraction * len(ids))), len(ids) - 1)
        test_ids = np.sort(np.random.default_rng(seed).choice(ids, size=k, replace=False))
    else:
        if isinstance(test_episodes, (int, np.integer, str)):
            test_episodes = [test_episodes]
        names = {dataset.name_of(i): i for i in ids.tolist()} if dataset.episode_names is not None else {}
        chosen = []
        for item in test_episodes:
            if isinstance(item, str) and item in names:
                chosen.append(names[item])
            elif isinstance(item, (int, np.integer)) and not isinstance(item, bool) and int(item) in set(ids.tolist()):
                chosen.append(int(item))
            else:
                known = f" nor a name ({sorted(names)[:10]})" if names else " nor a name (the dataset has no episode_names)"
                raise ValueError(
                    f"split_episodes: test episode {item!r} is neither an episode id ({_describe_ids(ids)}){known}."
                )
        test_ids = np.unique(np.asarray(chosen, dtype=np.int64))
        if len(test_ids) == 0:
            raise ValueError("split_episodes: test_episodes is empty; name at least one episode or pass None.")
        if len(test_ids) == len(ids):
            raise ValueError("split_episodes: every episode is a test episode; leave at least one for training.")
    test_mask = np.isin(dataset.episode, test_ids)
    return dataset.select(~test_mask), dataset.select(test_mask)


# ----------------------------------------------------------------- rollouts
def dataset_from_rollout(rollout: TensorDictBase, control_dt: float, *, system: LagrangianSystem | None = None,
                         coordinate_names: Sequence[str] | None = None, angular: Sequence[bool] | None = None,
                         metadata: dict | None = None, first_episode: int = 0) -> RobotDataset:
    """Turn env transitions into a dataset: one row per transition, at the state the transition starts from.

    Reads ``q``, ``qdot`` (the state at the start of the step), the force ``("next", "u_applied")`` (the force
    after actuator clipping; ``action`` when absent), ``("next", "qddot_true")`` when present (the simulator's
    acceleration at the start of the step, see :class:`~llearn_torchrl.envs.RigidBodyTrackingEnv`) and ``time``
    (else the step index times ``control_dt``). A rollout ``[T]`` is one episode; ``[*B, T]`` gives one per batch
    element, and a new one wherever ``is_init`` is set or the previous step's ``("next", "done")`` was.

    Args:
        rollout: transitions, time along the last batch dimension (``env.rollout(...)`` or a collector's batch).
        control_dt: seconds per transition (recorded in the metadata; sets ``t`` when there is no ``time``).
        system: the true model; fills ``mass_matrix``, ``coriolis_force``, ``gravity_force`` and, with the
            accelerations, ``inertial_force`` from ``system.terms(q, qdot)``.
        coordinate_names, angular: recorded in the metadata (``angular`` sets which inputs the fit treats as angles).
        metadata: further metadata entries.
        first_episode: id of the first episode (to append rollouts to one dataset).

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv, TwoLinkArm
        >>> env = Arm2DOFEnv("quintic", batch_size=2)
        >>> data = dataset_from_rollout(env.rollout(5), env.control_dt, system=TwoLinkArm())
        >>> len(data), data.episode_ids.tolist(), data.has_ground_truth
        (10, [0, 1], True)
    """
    if control_dt <= 0:
        raise ValueError(f"dataset_from_rollout: control_dt must be positive, got {control_dt}.")
    if rollout.batch_dims < 1:
        raise ValueError("dataset_from_rollout: expected transitions with a time dimension ([T] or [*B, T]), got batch_size [].")
    td = rollout.reshape(-1, rollout.shape[-1]) if rollout.batch_dims != 2 else rollout  # [B, T]
    B, T = td.shape
    keys = td.keys(include_nested=True)
    for key in ("q", "qdot"):
        if key not in keys:
            raise KeyError(f"dataset_from_rollout: the rollout has no {key!r} entry (expected the state at each step).")
    force_key = ("next", "u_applied") if ("next", "u_applied") in keys else "action"
    if force_key not in keys:
        raise KeyError("dataset_from_rollout: the rollout has neither ('next', 'u_applied') nor 'action' (the applied force).")
    start = torch.zeros(B, T, dtype=torch.bool)
    start[:, 0] = True
    if "is_init" in keys:
        start |= td["is_init"].reshape(B, T).bool()
    if ("next", "done") in keys:
        start[:, 1:] |= td["next", "done"].reshape(B, T)[:, :-1].bool()
    episode = (torch.cumsum(start.reshape(-1).long(), 0) - 1 + first_episode).numpy()
    flat = lambda key: td.get(key).reshape(B * T, -1).detach().to(torch.float64)  # noqa: E731
    q, qdot, tau = flat("q"), flat("qdot"), flat(force_key)
    qddot = flat(("next", "qddot_true")) if ("next", "qddot_true") in keys else None
    if "time" in keys:
        t = flat("time")[:, 0].numpy()
    else:  # step index within its episode
        index = torch.arange(B * T)
        first = torch.where(start.reshape(-1), index, torch.zeros_like(index)).cummax(0).values
        t = ((index - first).double() * control_dt).numpy()
    truth = {}
    if system is not None:
        param = next(system.parameters(), None)
        dtype = torch.float64 if param is None else param.dtype
        with torch.no_grad():
            D, C, G = system.terms(q.to(dtype), qdot.to(dtype))
            truth = {"mass_matrix": D, "coriolis_force": (C @ qdot.to(dtype).unsqueeze(-1)).squeeze(-1), "gravity_force": G}
            if qddot is not None:
                truth["inertial_force"] = (D @ qddot.to(dtype).unsqueeze(-1)).squeeze(-1)
        truth = {k: v.double().numpy() for k, v in truth.items()}
    meta = {"source": "rollout", "control_dt": float(control_dt), "force_key": "/".join(np.atleast_1d(force_key))}
    if coordinate_names is not None:
        meta["coordinate_names"] = [str(c) for c in coordinate_names]
    if angular is not None:
        meta["angular"] = [bool(a) for a in angular]
    return RobotDataset(episode=episode, t=t, q=q.numpy(), qdot=qdot.numpy(), tau=tau.numpy(),
                        qddot=None if qddot is None else qddot.numpy(), **truth, metadata={**meta, **(metadata or {})})


def concatenate_datasets(datasets: Sequence[RobotDataset], *, metadata: dict | None = None) -> RobotDataset:
    """One dataset of several with disjoint episode ids (e.g. the pieces :class:`DatasetRecorder` collected).

    Fields present in every part are kept; a field missing from any part is dropped (``qddot`` of a PyBullet
    rollout, say). Metadata: the first part's, updated with ``metadata``.

    Examples:
        >>> import numpy as np
        >>> a = RobotDataset(episode=np.zeros(2, int), t=np.array([0.0, 0.1]), q=np.zeros((2, 1)), tau=np.ones((2, 1)))
        >>> b = RobotDataset(episode=np.ones(3, int), t=np.array([0.0, 0.1, 0.2]), q=np.zeros((3, 1)), tau=np.ones((3, 1)))
        >>> concatenate_datasets([a, b]).episode_ids.tolist()
        [0, 1]
    """
    if not datasets:
        raise ValueError("concatenate_datasets: expected at least one dataset.")
    ids = [set(d.episode_ids.tolist()) for d in datasets]
    if sum(len(i) for i in ids) != len(set().union(*ids)):
        raise ValueError("concatenate_datasets: the datasets share episode ids; give each part its own.")
    fields = {}
    for name in ("episode", "t", *_VECTOR_FIELDS, "mass_matrix"):
        parts = [getattr(d, name) for d in datasets]
        if all(part is not None for part in parts):
            fields[name] = np.concatenate(parts)
    return RobotDataset(**fields, metadata={**datasets[0].metadata, **(metadata or {})})


class DatasetRecorder:
    """Collects env transitions batch by batch and turns them into one :class:`RobotDataset` (``save_dataset``).

    Each :meth:`add` converts a ``[*B, T]`` batch with :func:`dataset_from_rollout` (new episode ids; an episode a
    collector split over two batches becomes two episodes, each with its own times).

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv, TwoLinkArm
        >>> env = Arm2DOFEnv("quintic", batch_size=2)
        >>> recorder = DatasetRecorder(env.control_dt, system=TwoLinkArm())
        >>> recorder.add(env.rollout(4)); recorder.add(env.rollout(3))
        >>> data = recorder.dataset()
        >>> len(data), data.episode_ids.tolist()
        (14, [0, 1, 2, 3])
    """

    def __init__(self, control_dt: float, **kwargs) -> None:
        self.control_dt, self.kwargs, self.parts = float(control_dt), kwargs, []

    def add(self, rollout: TensorDictBase) -> None:
        first = int(self.parts[-1].episode.max()) + 1 if self.parts else 0
        self.parts.append(dataset_from_rollout(rollout, self.control_dt, first_episode=first, **self.kwargs))

    def dataset(self) -> RobotDataset:
        return concatenate_datasets(self.parts)


def arm_dataset(episodes: int = 20, samples: int = 150, *, log_dt: float = 1 / 48, substeps: int = 10, seed: int = 0,
                amplitude: float = 1.0, max_frequency: float = 0.6, torque_noise: float = 3.0,
                symmetric_force: bool = True, ground_truth: bool = True) -> RobotDataset:
    """A synthetic log of the 2-DOF arm (:class:`~llearn_torchrl.envs.Arm2DOFEnv`), for tests, benchmarks and docs.

    Each episode starts at rest hanging down and follows its own random reference (three sinusoids per joint up
    to ``max_frequency`` Hz, ``amplitude`` rad in all, faded in over the first half second) under a PD with
    gravity compensation plus a smooth random torque (three sinusoids, ``torque_noise`` N m in all), clipped to
    the arm's 30 N m. The controller runs ``substeps`` times per logged sample (a control loop faster than the
    log) and holds its force over each of its periods, so the true acceleration jumps a little at every logged
    instant. With ``symmetric_force`` a row logs the mean of the forces held just before and just after its
    instant, and the acceleration under that force (what a torque sensor averaging over the instant would give;
    eq. 4 holds exactly either way); without it, the force held from the instant on and the simulator's
    acceleration at the start of that control period. Rows carry ``qddot`` and, with ``ground_truth``, the true
    decomposition of eq. (4).

    Examples:
        >>> data = arm_dataset(episodes=2, samples=20)
        >>> len(data), data.n_dof, data.metadata["control_dt"]
        (40, 2, 0.020833333333333332)
    """
    from llearn_torchrl.envs import Arm2DOFEnv

    if episodes < 1 or samples < 2 or substeps < 1:
        raise ValueError(
            f"arm_dataset: expected episodes >= 1, samples >= 2, substeps >= 1, got {episodes}, {samples}, {substeps}."
        )
    env = Arm2DOFEnv("sine", batch_size=episodes, control_dt=log_dt / substeps, substeps=1, dtype=torch.float64)
    if samples * log_dt > env.trajectory.duration:
        raise ValueError(f"arm_dataset: at most {int(env.trajectory.duration / log_dt)} samples per episode at log_dt={log_dt}.")
    g = torch.Generator().manual_seed(seed)
    rand = lambda *shape: torch.rand(*shape, generator=g, dtype=torch.float64)  # noqa: E731
    omega = 2 * math.pi * (0.1 + (max_frequency - 0.1) * rand(2, episodes, 3, 2))  # rad/s: (reference, torque)
    phase = 2 * math.pi * rand(2, episodes, 3, 2)
    weight = rand(2, episodes, 3, 2)
    weight = weight / weight.sum(2, keepdim=True)
    amp_ref, amp_tau = amplitude * weight[0], torque_noise * weight[1]
    kp, kd = torch.tensor([150.0, 50.0], dtype=torch.float64), torch.tensor([20.0, 6.0], dtype=torch.float64)
    model, rise = env.system, 0.5  # the excitation fades in over ~rise seconds: no jump at the start

    def policy(td: TensorDictBase) -> TensorDictBase:
        t = td["time"]  # [B, 1]
        ramp, ramp_dot = 1 - torch.exp(-((t / rise) ** 2)), 2 * t / rise**2 * torch.exp(-((t / rise) ** 2))
        arg = omega[0] * t.unsqueeze(-1) + phase[0]
        s, s_dot = (amp_ref * torch.sin(arg)).sum(1), (amp_ref * omega[0] * torch.cos(arg)).sum(1)
        q_ref, qdot_ref = ramp * s, ramp_dot * s + ramp * s_dot
        wiggle = ramp * (amp_tau * torch.sin(omega[1] * t.unsqueeze(-1) + phase[1])).sum(1)
        u = kp * (q_ref - td["q"]) + kd * (qdot_ref - td["qdot"]) + model.gravity(td["q"]) + wiggle
        return td.set("action", u)

    full = env.rollout(samples * substeps, policy, break_when_any_done=False)
    rollout = full[:, ::substeps].clone()
    if symmetric_force:  # the mean of the forces held just before and just after each logged instant
        u = full["next", "u_applied"]
        before = torch.cat([u[:, :1], u[:, :-1]], 1)[:, ::substeps]
        tau = 0.5 * (before + rollout["next", "u_applied"])
        rollout["next", "u_applied"] = tau
        rollout["next", "qddot_true"] = model.forward_dynamics(rollout["q"], rollout["qdot"], tau)
    data = dataset_from_rollout(rollout, log_dt, system=model if ground_truth else None,
                                coordinate_names=env.coordinate_names, angular=(True, True),
                                metadata={"source": "arm_dataset", "seed": int(seed), "substeps": int(substeps)})
    return data.replace(episode_names=np.array([f"arm{i}" for i in range(episodes)]))
