"""A batch manifest (``track batch MANIFEST.toml``): the subjects whose templates the batch uses
or builds and the takes it tracks, read and checked before anything runs.

    [settings]                 # defaults of every take: any of the keys a [[takes]] entry takes
    particles = 200
    layers = 10

    [subjects.alice]
    capture = "alice_tpose"    # a capture or sequence folder: built by `recon build` into the batch
    frame = 0                  # optional: build from this frame of a sequence (`recon build --frame`)
    # or  template = "alice.npz"  (a template made already)

    [[takes]]
    sequence = "takes/walk1"   # a sequence folder (`track synth`, `track import`)
    subject = "alice"
    name = "walk1"             # optional: the sequence folder's name
    start = 0                  # optional, and frames (default: to the end)
    frames = 600
    seed = 0                   # optional: likelihood ("mi"), init (as `track run --init`), cameras,
    config = "apf.json"        # a JSON of tracker settings (as `track run --config`), particles, layers

Paths are relative to the manifest's folder. Every problem is an InputError naming the manifest
(or the file it names) before the batch starts anything.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from recon.errors import InputError

from .apf import APFConfig
from .config_file import config_from

TAKE_KEYS = {"sequence", "subject", "name", "start", "frames", "seed", "likelihood", "init", "cameras", "config",
             "particles", "layers"}
SUBJECT_KEYS = {"capture", "frame", "template"}


@dataclass
class Subject:
    """A subject: its template file, or the capture ``recon build`` makes it from (``frame`` of a sequence)."""
    name: str
    template: Path | None = None
    capture: Path | None = None
    frame: int | None = None


@dataclass
class Take:
    """One take to track: a sequence, its subject, the frames [start, stop) and the settings."""
    name: str
    sequence: Path
    subject: str
    start: int
    stop: int
    seed: int = 0
    likelihood: str = "mi"
    init: str | None = None
    cameras: list[str] | None = None
    config: APFConfig = field(default_factory=APFConfig)


@dataclass
class Manifest:
    """A checked manifest: where it lies, its subjects by name and its takes in order."""
    path: Path
    subjects: dict[str, Subject]
    takes: list[Take]


def _int(path: Path, where: str, key: str, v, low: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise InputError(path, f"{where}: {key} must be an integer >= {low}, got {v!r}")
    return v


def _file(path: Path, where: str, key: str, v, *, folder: bool) -> Path:
    if not isinstance(v, str) or not v:
        raise InputError(path, f"{where}: {key} must be a path (text), got {v!r}")
    p = (path.parent / v).resolve()
    if not (p.is_dir() if folder else p.is_file()):
        raise InputError(p, f"named by {path.name} ({where}: {key}) but {'no such folder' if folder else 'no such file'}")
    return p


def _plain_name(path: Path, where: str, name) -> str:
    """``name`` when it can be a folder name of the batch's output (no path, no control character,
    not hidden, at most 100 characters); InputError naming the manifest otherwise."""
    if (not isinstance(name, str) or not name or "/" in name or "\\" in name or name.startswith(".")
            or len(name) > 100 or any(ord(ch) < 32 for ch in name)):
        raise InputError(path, f"{where}: the name {name!r} must be a plain folder name (no '/', not hidden, "
                               "at most 100 characters)")
    return name


def _subject(path: Path, name: str, tab) -> Subject:
    where = f"[subjects.{name}]"
    _plain_name(path, where, name)
    if not isinstance(tab, dict):
        raise InputError(path, f"{where} must be a table")
    unknown = sorted(set(tab) - SUBJECT_KEYS)
    if unknown:
        raise InputError(path, f"{where}: unknown key(s) {unknown} (use {sorted(SUBJECT_KEYS)})")
    if ("template" in tab) == ("capture" in tab):
        raise InputError(path, f"{where}: give either template (a .npz) or capture (a folder to build it from)")
    if "template" in tab:
        if "frame" in tab:
            raise InputError(path, f"{where}: frame goes with capture (the frame to build from), not with template")
        return Subject(name, template=_file(path, where, "template", tab["template"], folder=False))
    frame = _int(path, where, "frame", tab["frame"]) if "frame" in tab else None
    return Subject(name, capture=_file(path, where, "capture", tab["capture"], folder=True), frame=frame)


def _take(path: Path, k: int, tab: dict, defaults: dict, subjects: dict) -> Take:
    from .sequence import open_sequence

    where = f"take {k + 1}" + (f" ({tab['name']!r})" if isinstance(tab.get("name"), str) else "")
    unknown = sorted(set(tab) - TAKE_KEYS)
    if unknown:
        raise InputError(path, f"{where}: unknown key(s) {unknown} (use {sorted(TAKE_KEYS)})")
    t = {**defaults, **tab}
    for key in ("sequence", "subject"):
        if key not in t:
            raise InputError(path, f"{where}: needs a {key}")
    if not isinstance(t["subject"], str) or t["subject"] not in subjects:
        raise InputError(path, f"{where}: subject {t['subject']!r} is not among [subjects] ({sorted(subjects)})")
    seq_dir = _file(path, where, "sequence", t["sequence"], folder=True)
    seq = open_sequence(seq_dir)
    start = _int(path, where, "start", t.get("start", 0))
    stop = seq.n_frames if "frames" not in t else start + _int(path, where, "frames", t["frames"], low=1)
    if not start < stop <= seq.n_frames:
        raise InputError(path, f"{where}: frames {start}..{stop - 1} are not all in {seq_dir.name}'s 0..{seq.n_frames - 1}")
    if "config" in t:
        from recon.fileio import read_json

        cfg_path = _file(path, where, "config", t["config"], folder=False)
        cfg = config_from(read_json(cfg_path, what="config file", expect=None), cfg_path)
    else:
        cfg = APFConfig()
    for key in ("particles", "layers"):
        if key in t:
            setattr(cfg, key, _int(path, where, key, t[key], low=1))
    try:
        cfg.check()
    except ValueError as e:
        raise InputError(path, f"{where}: bad tracker setting: {e}") from None
    from .levels import working_size_problem

    small = working_size_problem(seq.cameras, cfg.scale)
    if small:
        raise InputError(path, f"{where}: {small}")
    likelihood = t.get("likelihood", "mi")
    from .likelihood import make_likelihood

    try:
        make_likelihood(likelihood)
    except (ValueError, TypeError, AttributeError) as e:
        raise InputError(path, f"{where}: likelihood: {e}") from None
    init = t.get("init")
    if init is not None and init not in ("auto", "tpose"):
        init = str(_file(path, where, "init", init, folder=False))
    cameras = t.get("cameras")
    if cameras is not None and (not isinstance(cameras, list) or not cameras
                                or not all(isinstance(c, str) and c in seq.camera_names for c in cameras)
                                or len(set(cameras)) != len(cameras)):
        raise InputError(path, f"{where}: cameras must be a list of {seq_dir.name}'s cameras {seq.camera_names}, "
                               "each once")
    name = _plain_name(path, where, t.get("name", seq_dir.name))
    return Take(name, seq_dir, t["subject"], start, stop, _int(path, where, "seed", t.get("seed", 0)), likelihood,
                init, cameras, cfg)


def read_manifest(path: str | Path) -> Manifest:
    """The manifest at ``path``, every subject, take, sequence and setting checked (see the module docstring)."""
    from recon.fileio import read_toml

    path = Path(path).resolve()
    doc = read_toml(path, what="manifest file")
    unknown = sorted(set(doc) - {"settings", "subjects", "takes"})
    if unknown:
        raise InputError(path, f"unknown table(s) {unknown} (use [settings], [subjects.NAME], [[takes]])")
    defaults = doc.get("settings", {})
    if not isinstance(defaults, dict) or set(defaults) - (TAKE_KEYS - {"name"}):
        bad = sorted(set(defaults) - (TAKE_KEYS - {"name"})) if isinstance(defaults, dict) else defaults
        raise InputError(path, f"[settings] may hold only {sorted(TAKE_KEYS - {'name'})}, not {bad}")
    if not isinstance(doc.get("subjects", {}), dict):
        raise InputError(path, "subjects must be tables: [subjects.NAME] with template = ... or capture = ...")
    subjects = {n: _subject(path, n, tab) for n, tab in doc.get("subjects", {}).items()}
    takes_doc = doc.get("takes", [])
    if not isinstance(takes_doc, list) or not takes_doc or not all(isinstance(t, dict) for t in takes_doc):
        raise InputError(path, "needs at least one [[takes]] entry")
    takes = [_take(path, k, tab, defaults, subjects) for k, tab in enumerate(takes_doc)]
    names = [t.name for t in takes]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(path, f"take name(s) {dupes} appear more than once: give each take its own name")
    return Manifest(path, subjects, takes)
