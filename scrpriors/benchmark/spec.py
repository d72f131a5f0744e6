"""The benchmark spec: a TOML file naming scenes, methods, priors, seeds and frame subsamples,
read and checked as a whole (keys, types, names) before anything runs (docs/formats.md)."""

from __future__ import annotations

import dataclasses
import re
from dataclasses import MISSING, dataclass
from pathlib import Path
from typing import Any

from scrpriors.data.loader import LAYOUTS, select_frames
from scrpriors.data.seven_scenes import SPLITS
from scrpriors.mapping.config import PRESETS
from scrpriors.mapping.priors import PRIOR_SETTINGS, PRIORS
from scrpriors.settings import limits_problem, setting

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

KINDS = ("ace", "glace", "ensemble", "reconstruct")
"""What a method runs: `map` with ACE's head, GLACE's, an ensemble of heads (all three then
`localize` + `evaluate-depth`), or `reconstruct` then `evaluate-poses`."""
RELOCALIZATION_KINDS = KINDS[:3]
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
"""Scene and method names: they become parts of folder names."""


class SpecError(ValueError):
    """A spec that cannot run; the message names the file, the key and the fix."""


@dataclass(frozen=True)
class SceneSpec:
    """One `[[scenes]]` entry: where a scene's mapping and query frames are and how to read them."""

    path: Path = setting(MISSING, "the scene folder (or video file), relative to the spec's folder")
    name: str = setting("", "the scene's name in run ids and tables; default: the folder's name")
    layout: str = setting("auto", "the folder's layout, as `--layout`", choices=LAYOUTS)
    split: str = setting("train", "the mapping split of layouts that have one, as `--split`", choices=SPLITS)
    frames: str = setting("all", "the mapping frames (a reconstruction's images), as `--frames`")
    pose_list: Path | None = setting(None, "replaces the mapping frames' poses, as `--pose-list`")
    query_path: Path | None = setting(None, "the query scene's folder; default: path")
    query_split: str = setting("test", "the query split of layouts that have one", choices=SPLITS)
    query_frames: str = setting("all", "the query frames, as `--frames`")
    query_pose_list: Path | None = setting(None, "replaces the query frames' poses, as `--pose-list`")


@dataclass(frozen=True)
class MethodSpec:
    """A method of the sweep: a kind and the options its table gives the stage's config."""

    name: str
    kind: str
    options: dict[str, Any]


@dataclass(frozen=True)
class SweepSpec:
    """A whole spec: every combination of scene, method, prior, subsample and seed is one run."""

    source: Path = setting(MISSING, "the spec file")
    scenes: tuple[SceneSpec, ...] = setting(MISSING, "the scenes, `[[scenes]]` tables")
    methods: tuple[MethodSpec, ...] = setting(MISSING, "the methods, in the order `methods` lists them")
    prior_options: dict[str, dict[str, Any]] = setting(MISSING, "`[prior.NAME]` tables: settings of that prior")
    localize_options: dict[str, Any] = setting(MISSING, "the `[localize]` table: settings of `localize`")
    priors: tuple[str, ...] = setting(("none",), "the priors every method runs with; 'none' is the baseline")
    seeds: tuple[int, ...] = setting((0,), "the seeds of each map or reconstruction")
    subsample: tuple[str, ...] = setting(("all",), "selections among each scene's mapping frames, as `--frames`")
    preset: str | None = setting(None, "'cpu' or 'paper'; default: paper with CUDA, else cpu", choices=tuple(PRESETS))
    device: str = setting("auto", "'cpu', 'cuda', or 'auto' (CUDA when present) for every stage")


TOP_LEVEL_KEYS = ("scenes", "methods", "priors", "seeds", "subsample", "preset", "device", "method", "prior",
                  "localize")
DEVICES = ("auto", "cpu", "cuda")
PATH_KEYS = ("path", "pose_list", "query_path", "query_pose_list")
"""The keys of a scene that are paths, relative to the spec's folder."""


def _fail(source: Path, where: str, problem: str) -> SpecError:
    return SpecError(f"{source}: {where}: {problem}")


def _strings(source: Path, key: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise _fail(source, key, f"expected a non-empty list of strings, e.g. {key} = [\"...\"]; got {value!r}")
    repeated = next((v for v in value if value.count(v) > 1), None)
    if repeated is not None:
        raise _fail(source, key, f"{repeated!r} is listed twice")
    return tuple(value)


def _seeds(source: Path, value: Any) -> tuple[int, ...]:
    if not isinstance(value, list) or not value or not all(type(v) is int and v >= 0 for v in value):
        raise _fail(source, "seeds", f"expected a non-empty list of integers >= 0, e.g. [0, 1, 2]; got {value!r}")
    if len(set(value)) < len(value):
        raise _fail(source, "seeds", f"a seed is listed twice in {value!r}")
    return tuple(value)


def _check_selection(source: Path, where: str, selection: str) -> None:
    try:
        select_frames(1, selection)
    except ValueError as error:
        raise _fail(source, where, str(error)) from None


def _table(source: Path, key: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise _fail(source, key, f"expected a table ([{key}]); got {value!r}")
    return value


def _scene(source: Path, index: int, entry: Any) -> SceneSpec:
    where = f"[[scenes]] entry {index + 1}"
    entry = _table(source, where, entry)
    fields = {f.name: f for f in dataclasses.fields(SceneSpec)}
    unknown = sorted(set(entry) - set(fields))
    if unknown:
        raise _fail(source, where, f"unknown key {unknown[0]!r}; a scene takes {', '.join(fields)}")
    if "path" not in entry:
        raise _fail(source, where, "no path; give the scene folder, e.g. path = \"data/redkitchen\"")
    values: dict[str, Any] = {}
    for key, value in entry.items():
        if not isinstance(value, str):
            raise _fail(source, f"{where} {key}", f"expected a string; got {value!r}")
        problem = limits_problem(value, choices=fields[key].metadata.get("choices"))
        if problem:
            raise _fail(source, f"{where} {key}", f"{problem}; got {value!r}")
        # Relative to the spec, so that it runs the same from any folder.
        values[key] = (source.resolve().parent / Path(value).expanduser()).resolve() if key in PATH_KEYS else value
    for key in ("frames", "query_frames"):
        if key in values:
            _check_selection(source, f"{where} {key}", values[key])
    name = values.get("name") or values["path"].name
    if not NAME.fullmatch(name):
        raise _fail(source, where, f"name {name!r}: use letters, digits, '.', '_' and '-' (set name = \"...\")")
    return SceneSpec(**(values | {"name": name}))


def _method(source: Path, name: str, tables: dict[str, Any]) -> MethodSpec:
    if not NAME.fullmatch(name):
        raise _fail(source, "methods", f"method name {name!r}: use letters, digits, '.', '_' and '-'")
    options = dict(_table(source, f"[method.{name}]", tables.get(name, {})))
    kind = options.pop("kind", name if name in KINDS else None)
    if kind is None:
        raise _fail(
            source, "methods", f"unknown method {name!r}: a method is one of {', '.join(KINDS)}, or any name with a "
            f"[method.{name}] table that says kind = one of those"
        )
    if kind not in KINDS:
        raise _fail(source, f"[method.{name}] kind", f"must be one of {', '.join(KINDS)}; got {kind!r}")
    return MethodSpec(name, kind, options)


def _prior_tables(source: Path, priors: tuple[str, ...], tables: dict[str, Any]) -> dict[str, dict[str, Any]]:
    for name in tables:
        if name not in priors:
            raise _fail(source, f"[prior.{name}]", f"{name!r} is not in priors; add it or drop the table")
    options = {name: dict(_table(source, f"[prior.{name}]", tables.get(name, {}))) for name in priors}
    for name, table in options.items():
        other = next((key for key in table if key not in PRIOR_SETTINGS), None)
        if other is not None:
            raise _fail(
                source, f"[prior.{name}]", f"{other!r} is not a prior's setting; a [prior.NAME] table takes "
                f"{', '.join(PRIOR_SETTINGS)}, and other settings go in [method.NAME]"
            )
    return options


def _default(key: str) -> Any:
    """The value a spec without `key` has, as TOML would give it."""
    default = next(f.default for f in dataclasses.fields(SweepSpec) if f.name == key)
    return list(default) if isinstance(default, tuple) else default


def parse_spec(source: Path, document: dict[str, Any]) -> SweepSpec:
    """The spec `document` (parsed TOML) read from `source`, with its names and keys checked."""
    unknown = sorted(set(document) - set(TOP_LEVEL_KEYS))
    if unknown:
        raise _fail(source, unknown[0], f"unknown key; a spec takes {', '.join(TOP_LEVEL_KEYS)}")
    for key in ("scenes", "methods"):
        if key not in document:
            raise _fail(source, key, "missing; see docs/formats.md, 'Benchmark spec'")
    entries = document["scenes"]
    if not isinstance(entries, list) or not entries:
        raise _fail(source, "scenes", "expected one or more [[scenes]] tables")
    scenes = tuple(_scene(source, i, entry) for i, entry in enumerate(entries))
    names = [scene.name for scene in scenes]
    repeated = next((n for n in names if names.count(n) > 1), None)
    if repeated is not None:
        raise _fail(source, "[[scenes]]", f"two scenes are named {repeated!r}; give one a name = \"...\"")
    method_tables = _table(source, "method", document.get("method", {}))
    method_names = _strings(source, "methods", document["methods"])
    stray = next((name for name in method_tables if name not in method_names), None)
    if stray is not None:
        raise _fail(source, f"[method.{stray}]", f"{stray!r} is not in methods; add it or drop the table")
    methods = tuple(_method(source, name, method_tables) for name in method_names)
    priors = _strings(source, "priors", document.get("priors", _default("priors")))
    bad = next((p for p in priors if p not in PRIORS), None)
    if bad is not None:
        raise _fail(source, "priors", f"unknown prior {bad!r}; choose from {', '.join(PRIORS)}")
    subsample = _strings(source, "subsample", document.get("subsample", _default("subsample")))
    for selection in subsample:
        _check_selection(source, "subsample", selection)
    preset = document.get("preset", _default("preset"))
    if preset is not None and preset not in PRESETS:
        raise _fail(source, "preset", f"must be one of {', '.join(PRESETS)}; got {preset!r}")
    device = document.get("device", _default("device"))
    if device not in DEVICES:
        raise _fail(source, "device", f"must be one of {', '.join(DEVICES)}; got {device!r}")
    return SweepSpec(
        source=source,
        scenes=scenes,
        methods=methods,
        priors=priors,
        seeds=_seeds(source, document.get("seeds", _default("seeds"))),
        subsample=subsample,
        preset=preset,
        device=device,
        prior_options=_prior_tables(source, priors, _table(source, "prior", document.get("prior", {}))),
        localize_options=dict(_table(source, "localize", document.get("localize", {}))),
    )


def read_spec(path: Path) -> SweepSpec:
    """The spec in the TOML file `path`."""
    path = Path(path)
    if not path.is_file():
        raise SpecError(f"{path}: no such spec file")
    try:
        document = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise SpecError(f"{path}: not valid TOML: {error}") from None
    return parse_spec(path, document)
