"""The runs of a sweep: every seed x scene x subsample x method x prior, each with the configs
of its stages, built (so checked) before any run starts, and an id that changes with
anything that changes its result, the contents of the weights files it reads included."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from scrpriors.benchmark.options import build, settings_of
from scrpriors.benchmark.spec import MethodSpec, SceneSpec, SpecError, SweepSpec
from scrpriors.localize.localizer import LocalizeConfig
from scrpriors.localize.ransac import RansacConfig
from scrpriors.mapping.config import PRESETS, MappingConfig
from scrpriors.mapping.priors import PRIORS
from scrpriors.monodepth.network import depth_network_file, load_depth_network
from scrpriors.nets.encoder import encoder_file, load_encoder
from scrpriors.prior_models.depth_prior import load_depth_prior
from scrpriors.prior_models.diffusion_model import diffusion_prior_file, load_diffusion_model
from scrpriors.settings import config_with_preset
from scrpriors.sfm.config import PRESETS as RECONSTRUCT_PRESETS
from scrpriors.sfm.config import ReconstructConfig

SET_BY_SWEEP = {"prior": "priors", "seed": "seeds", "preset": "the top-level preset", "device": "the top-level device"}
"""Config fields a method's table may not set: the sweep sets them for every run."""
MACHINE_ONLY = ("device", "checkpoint_seconds")
"""Config fields that change where or how often a run computes, not its result: not in the run id."""


@dataclass(frozen=True)
class Run:
    """One run of the sweep: a scene (mapping frames subsampled), a method with a prior, a seed."""

    id: str
    scene: SceneSpec
    method: str
    kind: str
    prior: str
    subsample: str
    seed: int
    device: str
    mapping: MappingConfig | None
    """The relocalization methods' `map` settings; None for reconstruct."""
    localize: LocalizeConfig | None
    """The relocalization methods' `localize` settings; None for reconstruct."""
    reconstruct: ReconstructConfig | None
    """The reconstruct method's settings; None for the others."""

    @property
    def group(self) -> tuple[str, str, str, str]:
        """The table row this run is one seed of: scene, method, subsample, prior."""
        return self.scene.name, self.method, self.subsample, self.prior


def _mapping_config(spec: SweepSpec, method: MethodSpec, prior: str, seed: int, preset: str) -> MappingConfig:
    where = f"{spec.source}: [method.{method.name}]"
    set_elsewhere = dict(SET_BY_SWEEP)
    if method.kind != "ensemble":
        set_elsewhere |= {"head": f"kind = {method.kind!r}", "clusters": 'kind = "ensemble", with clusters = N there'}
    values = settings_of(MappingConfig, method.options, where, "scrpriors map", set_elsewhere)
    if method.kind == "ensemble" and values.get("clusters", 1) < 2:
        raise SpecError(f'{where}: kind = "ensemble" needs clusters = N, at least 2')
    if method.kind != "ensemble":
        values["head"] = method.kind
    prior_values = settings_of(
        MappingConfig, spec.prior_options[prior], f"{spec.source}: [prior.{prior}]", "scrpriors map", SET_BY_SWEEP
    )
    settings = values | prior_values | {"prior": prior, "seed": seed, "device": spec.device}
    return build(
        f"{where} with prior {prior}", lambda: config_with_preset(MappingConfig, PRESETS, preset, **settings)
    )


def _reconstruct_config(spec: SweepSpec, method: MethodSpec, prior: str, seed: int, preset: str) -> ReconstructConfig:
    where = f"{spec.source}: [method.{method.name}]"
    command = "scrpriors reconstruct"
    values = settings_of(ReconstructConfig, method.options, where, command, SET_BY_SWEEP)
    prior_where = f"{spec.source}: [prior.{prior}] (for method {method.name})"
    prior_values = settings_of(ReconstructConfig, spec.prior_options[prior], prior_where, command, SET_BY_SWEEP)
    settings = values | prior_values | {"prior": prior, "seed": seed, "device": spec.device}
    return build(
        f"{where} with prior {prior}",
        lambda: config_with_preset(ReconstructConfig, RECONSTRUCT_PRESETS, preset, **settings),
    )


def _localize_config(spec: SweepSpec) -> LocalizeConfig:
    """The `[localize]` table: LocalizeConfig's settings and its RANSAC's, in one table as on the command line."""
    where = f"{spec.source}: [localize]"
    own = {f.name for f in dataclasses.fields(LocalizeConfig)} - {"ransac"}
    table = spec.localize_options
    known = sorted(own - set(SET_BY_SWEEP)) + [f.name for f in dataclasses.fields(RansacConfig)]
    unknown = next((key for key in table if key not in known and key not in SET_BY_SWEEP), None)
    if unknown is not None:
        raise SpecError(
            f"{where}: {unknown!r} is not a setting of `scrpriors localize`; its settings: {', '.join(known)}"
        )
    ransac_table = {key: value for key, value in table.items() if key not in own}
    values = settings_of(
        LocalizeConfig, {key: table[key] for key in table if key in own}, where, "scrpriors localize", SET_BY_SWEEP
    )
    ransac = settings_of(RansacConfig, ransac_table, where, "scrpriors localize", {})
    return build(
        where,
        lambda: LocalizeConfig(**values, device=spec.device, ransac=dataclasses.replace(RansacConfig(), **ransac)),
    )


def _identity(config: Any) -> dict[str, Any]:
    return {k: v for k, v in dataclasses.asdict(config).items() if k not in MACHINE_ONLY}


def run_id(scene: SceneSpec, method: MethodSpec, prior: str, subsample: str, seed: int, configs: list[Any]) -> str:
    """'SCENE_METHOD_PRIOR_SUBSAMPLE_seedN_HASH': readable, and the hash of the scene's
    frames, every stage setting and the weights the first stage reads, so that a changed
    option or weights file is a new run, never a reused result."""
    identity = {
        "scene": dataclasses.asdict(scene),
        "method": method.name,
        "kind": method.kind,
        "subsample": subsample,
        "configs": [_identity(config) for config in configs],
        "weights": _weights_identity(configs[0]),
    }
    digest = hashlib.sha256(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()[:10]
    readable = [scene.name, method.name, prior, re.sub(r"[^A-Za-z0-9.-]", "-", subsample), f"seed{seed}"]
    return "_".join(readable + [digest])


def plan_runs(spec: SweepSpec, preset: str) -> list[Run]:
    """Every run of `spec`, seeds outermost (a sweep stopped early has whole seeds to compare),
    with `preset` where the spec names none."""
    preset = spec.preset or preset
    localize = _localize_config(spec) if any(m.kind != "reconstruct" for m in spec.methods) else None
    runs = []
    for seed in spec.seeds:
        for scene in spec.scenes:
            for subsample in spec.subsample:
                for method in spec.methods:
                    for prior in spec.priors:
                        if method.kind == "reconstruct":
                            configs = [_reconstruct_config(spec, method, prior, seed, preset)]
                            mapping, located, reconstruct = None, None, configs[0]
                        else:
                            configs = [_mapping_config(spec, method, prior, seed, preset), localize]
                            mapping, located, reconstruct = configs[0], localize, None
                        identity = run_id(scene, method, prior, subsample, seed, configs)
                        runs.append(Run(identity, scene, method.name, method.kind, prior, subsample, seed,
                                        spec.device, mapping, located, reconstruct))
    return runs


@dataclass(frozen=True)
class WeightsSetting:
    """A setting that names a weights file: what reads it (and refuses a wrong one), and the
    file a value names (a shipped name resolved as its loader resolves it)."""

    load: Callable[[str], object]
    file: Callable[[str], Path]


WEIGHT_SETTINGS = {
    "encoder": WeightsSetting(load_encoder, encoder_file),
    "diffusion_prior": WeightsSetting(load_diffusion_model, diffusion_prior_file),
    "depth_network": WeightsSetting(lambda value: load_depth_network(value, torch.device("cpu")), depth_network_file),
    "depth_prior": WeightsSetting(load_depth_prior, Path),
}
"""The settings that name a weights file (or, for `depth_prior`, a fitted prior's)."""


def _weights_read(config: MappingConfig | ReconstructConfig) -> list[tuple[str, str]]:
    """The (setting, value) pairs of the weights files a run with `config` reads: its encoder,
    those its prior's settings name (`PRIORS`) where set, and the depth network where the
    reconstruction's seed uses it."""
    read = {"encoder", *PRIORS[config.prior].settings}
    if isinstance(config, ReconstructConfig) and config.seed_without_depth == "network":
        read.add("depth_network")
    values = [(setting, getattr(config, setting, None)) for setting in WEIGHT_SETTINGS if setting in read]
    return [(setting, value) for setting, value in values if value is not None]


@functools.cache
def _contents_digest(path: Path, size: int, mtime_ns: int) -> str:
    """The file's sha256, read once per version of it (size and time are the cache's key only:
    a fresh checkout has new times but the same digest)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _weights_identity(config: MappingConfig | ReconstructConfig) -> dict[str, str | None]:
    """The digest of each weights file a run reads, so that a retrained file, or new shipped
    weights under the same name, makes a new run; None where the value names no file
    ('random:0', 'dense-sift', or a missing file, which `check_weight_files` refuses)."""
    identity = {}
    for setting, value in _weights_read(config):
        path = WEIGHT_SETTINGS[setting].file(value)
        stat = path.stat() if path.is_file() else None
        identity[setting] = None if stat is None else _contents_digest(path.resolve(), stat.st_size, stat.st_mtime_ns)
    return identity


def check_weight_files(source: Path, runs: list[Run]) -> None:
    """Load each weights file (encoder, diffusion prior, depth network) the runs of the spec
    `source` read, once, so that a missing or wrong file is refused before the first run starts
    rather than hours into the sweep."""
    checked = set()
    for run in runs:
        for setting, value in _weights_read(run.reconstruct or run.mapping):
            if (setting, value) in checked:
                continue
            checked.add((setting, value))
            try:
                WEIGHT_SETTINGS[setting].load(value)
            except (OSError, ValueError) as error:
                raise SpecError(f"{source}: [method.{run.method}] {setting}: {error}") from None
