"""`reconstruct`: ACE0's neural structure-from-motion loop, resumable round by round.

Seed (one image mapped alone, the best of a few candidates; or COLMAP's registration with
--init colmap) -> rounds of mapping the registered images with their current poses
(warm-started head, pose and focal refinement) and re-registering every image -> when
registration stops growing, a fresh head refitted on all registered images -> a last
registration gives the poses written out. With --init colmap the images COLMAP registered
keep its bundle-adjusted poses and focal length throughout, unless RANSAC on the final map
contradicts one (--release-held); the rest are registered by RANSAC-PnP against heads fitted
to them.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from scrpriors.data.scene import DatasetError
from scrpriors.localize.ransac import RansacConfig
from scrpriors.mapping.config import MappingConfig
from scrpriors.mapping.prior_base import Prior
from scrpriors.mapping.priors import PRIORS, build_prior
from scrpriors.monodepth.network import DepthNetwork, load_depth_network
from scrpriors.nets.encoder import for_inference, load_encoder
from scrpriors.nets.head import Head
from scrpriors.output_paths import check_new_folder
from scrpriors.resumable import WorkFolder
from scrpriors.runtime import resolve_device
from scrpriors.sfm.colmap_start import colmap_start, require_pycolmap
from scrpriors.sfm.config import ACE0_PRIOR_WEIGHTS, ReconstructConfig
from scrpriors.sfm.features import MEASURED, FeatureCache, build_feature_cache
from scrpriors.sfm.inputs import ReconstructionInput
from scrpriors.sfm.outputs import write_outputs
from scrpriors.sfm.poses_file import PAPER_MIN_CONFIDENCE, is_registered
from scrpriors.sfm.registration import EncodedImages, HeldCheck, Registration, register_images, with_focal_factor
from scrpriors.sfm.rounds import RoundRecord, nearly_all, rounds_over
from scrpriors.sfm.schedule import OneCycle, WarmupCooldown
from scrpriors.sfm.seeding import ROUND_TAU, choose_seed, search_focal
from scrpriors.sfm.training import TrainingPlan, train_head

logger = logging.getLogger(__name__)

STATE = "state.pt"
"""The work folder's state after the last finished stage."""

@dataclass
class ReconstructionResult:
    out: Path
    images: int
    registered: int
    rounds: list[RoundRecord]
    focal: float
    seconds: float


@dataclass
class _State:
    """Where a run stands after the seed or a round: enough to carry on from there."""

    round: int
    head: dict
    world_to_cam_n44: np.ndarray
    inliers_n: np.ndarray
    focal_factor: float
    history: list[RoundRecord]
    seconds: float
    finished: bool
    """The rounds are over: what remains is the final refit."""
    held_n: np.ndarray
    """(N,) bool: images whose pose is COLMAP's (--init colmap), kept through every stage."""

    def held_poses(self) -> dict[int, np.ndarray]:
        return {int(i): self.world_to_cam_n44[i] for i in np.flatnonzero(self.held_n)}

    def to_payload(self) -> dict:
        return {
            "round": self.round,
            "head": self.head,
            "world_to_cam_n44": torch.from_numpy(self.world_to_cam_n44),
            "inliers_n": torch.from_numpy(self.inliers_n),
            "focal_factor": self.focal_factor,
            "history": [asdict(r) for r in self.history],
            "seconds": self.seconds,
            "finished": self.finished,
            "held_n": torch.from_numpy(self.held_n),
        }

    @classmethod
    def from_payload(cls, payload: dict) -> _State:
        return cls(
            payload["round"],
            payload["head"],
            payload["world_to_cam_n44"].numpy(),
            payload["inliers_n"].numpy(),
            payload["focal_factor"],
            [RoundRecord(**r) for r in payload["history"]],
            payload["seconds"],
            payload["finished"],
            payload["held_n"].numpy(),
        )


def _fingerprint(inputs: ReconstructionInput, config: ReconstructConfig, encoder_sha: str,
                 depth_network_stamp: list | None) -> str:
    """What a resumed run must share: settings, every image, depth and seeding-depth file, the
    encoder's weights and the depth network's file, each by size and modification time."""
    settings = {k: v for k, v in asdict(config).items() if k != "device"}
    files = []
    for frame, seed_depth in zip(inputs.frames, inputs.seed_depth, strict=True):
        paths = [frame.image_path] + ([frame.depth.path] if frame.depth else [])
        paths += [seed_depth.path] if seed_depth else []
        files.append([frame.name] + [[str(p), p.stat().st_size, p.stat().st_mtime_ns] for p in paths])
    payload = {"config": settings, "files": files, "encoder": encoder_sha, "depth_network": depth_network_stamp,
               "intrinsics": [asdict(f.intrinsics) for f in inputs.frames]}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def _prior(config: ReconstructConfig) -> tuple[Prior | None, str]:
    weight = config.prior_weight
    if weight is None:
        weight = ACE0_PRIOR_WEIGHTS.get(config.prior)
    prior = build_prior(config.prior, weight, config.laplace_mu, config.laplace_b, config.diffusion_prior)
    return prior, PRIORS[config.prior].default_structure


def _check(inputs: ReconstructionInput, config: ReconstructConfig, prior: Prior | None, out: Path) -> None:
    check_new_folder(out, "the reconstruction")
    if prior is not None and prior.needs_depth and not inputs.has_depth:
        raise DatasetError(
            f"--prior {config.prior} needs a depth map for every image: give --depth DIR or a scene with depth/"
        )


def _depth_network(inputs: ReconstructionInput, config: ReconstructConfig, prior: Prior | None,
                   device: torch.device) -> DepthNetwork | None:
    """The depth network, where the seed (or, with it, COLMAP's metric scale) or the prior uses
    it: the seed when no image has measured or seeding depth."""
    seeds_from_network = config.seed_without_depth == "network" and not inputs.has_seeding_depth
    if seeds_from_network or (prior is not None and prior.needs_network_depth):
        return load_depth_network(config.depth_network, device)
    return None


def registration_ransac(config: ReconstructConfig) -> RansacConfig:
    """The solver every registration of a reconstruction runs."""
    iterations = config.registration_iterations
    first = min(iterations, RansacConfig().min_iterations)  # --registration-iterations may be below it
    return RansacConfig(max_iterations=iterations, min_iterations=first, seed=config.seed)


class _Reconstruction:
    """The pieces every stage uses: inputs, features, encoder, prior, solver."""

    def __init__(self, inputs: ReconstructionInput, config: ReconstructConfig, prior: Prior | None,
                 structure: str, encoder, device: torch.device, cache: FeatureCache) -> None:
        self.inputs, self.config, self.prior, self.structure = inputs, config, prior, structure
        self.device, self.cache = device, cache
        self.encoded = EncodedImages(encoder, device)
        self.refine_focal = (not inputs.focal_known) if config.refine_focal is None else config.refine_focal
        self.ransac = registration_ransac(config)

    def register_all(self, head: Head, focal_factor: float, desc: str,
                     held: dict[int, np.ndarray] | None = None) -> Registration:
        """Every image's pose against `head`; those in `held` keep theirs, scored against it."""
        return register_images(self.encoded, head, list(self.inputs.frames), focal_factor, self.ransac, desc,
                               held_world_to_cam=held)

    def register_final(self, head: Head, focal_factor: float, held: dict[int, np.ndarray]) -> Registration:
        """The outputs' registration: with each image's points, the held poses checked (--release-held)."""
        config = self.config
        check = None
        if config.release_held and held:
            check = HeldCheck(config.release_held_deg, config.release_held_m, config.release_held_inliers)
        return register_images(self.encoded, head, list(self.inputs.frames), focal_factor, self.ransac,
                               "final register", config.point_cloud_error_px, held, check)

    def _depth(self, images: list[int]) -> torch.Tensor | None:
        if self.cache.depth_n2 is None or not self.inputs.has_depth:
            return None
        return self.cache.depth_n2[self.cache.rows_of(images), MEASURED]

    def _network_depth(self, images: list[int]) -> torch.Tensor | None:
        if self.prior is None or not self.prior.needs_network_depth:
            return None
        return self.cache.network_n2[self.cache.rows_of(images)]

    def plan(self, images: list[int], state: _State, schedule, tau: float | None, pose_wait: int,
             seed: int, desc: str) -> TrainingPlan:
        return TrainingPlan(
            images=images,
            world_to_cam_m44=state.world_to_cam_n44[images],
            intrinsics=[with_focal_factor(self.inputs.frames[i].intrinsics, state.focal_factor) for i in images],
            schedule=schedule,
            structure=self.structure,
            prior=self.prior,
            depth_m=self._depth(images),
            network_depth_m2=self._network_depth(images),
            tau=tau,
            refine_poses=self.config.refine_poses,
            # COLMAP's bundle adjustment refined the focal length with the poses it holds.
            refine_focal=self.refine_focal and not state.held_n.any(),
            pose_wait=pose_wait,
            batch_size=self.config.batch_size,
            refinement_lr=self.config.refinement_lr,
            seed=seed,
            desc=desc,
            held_m=state.held_n[images],
        )

    def chosen_n(self, inliers_n: np.ndarray, held_n: np.ndarray) -> np.ndarray:
        """(N,) bool: the images a round maps, above --registration-confidence or held."""
        return (inliers_n > self.config.registration_confidence) | held_n

    def registered(self, state: _State) -> list[int]:
        return [int(i) for i in np.flatnonzero(self.chosen_n(state.inliers_n, state.held_n))]

    def focal_px(self, focal_factor: float) -> float:
        return self.inputs.frames[0].intrinsics.fx * focal_factor


def _seed_state(run: _Reconstruction, start: float) -> _State:
    config = run.config
    seed = choose_seed(run.inputs, run.cache, run.encoded, config, run.ransac, run.device)
    if run.refine_focal and config.focal_search:
        seed = search_focal(seed, run.inputs, run.cache, run.encoded, config, run.ransac, run.device)
    logger.info("seed image %s registers %.1f %% of the scoring images at focal %.1f px",
                run.inputs.frames[seed.image].name, 100 * seed.rate, run.focal_px(seed.focal_factor))
    if len(seed.scoring_images) == len(run.inputs):
        registration = seed.registration
    else:
        registration = run.register_all(seed.head, seed.focal_factor, "register")
    inliers = registration.inliers_n.copy()
    inliers[seed.image] = max(int(inliers[seed.image]), config.registration_confidence + 1)
    world_to_cam = registration.world_to_cam_n44.copy()
    world_to_cam[seed.image] = np.eye(4)
    registered = inliers > config.registration_confidence
    seconds = time.perf_counter() - start
    record = RoundRecord(0, 1, int(registered.sum()), run.focal_px(seed.focal_factor), config.seed_iterations,
                         seconds)
    return _State(0, seed.head.state_dict(), world_to_cam, inliers, seed.focal_factor, [record], seconds, False,
                  np.zeros(len(run.inputs), bool))


def _colmap_state(run: _Reconstruction, folder: Path, depth_network: DepthNetwork | None,
                  start: float) -> _State | None:
    """The state COLMAP's registration gives, in place of the seed; None (seed instead) when
    it registers fewer than two images."""
    config = run.config
    colmap = colmap_start(run.inputs, folder, run.refine_focal, depth_network, config.laplace_mu,
                          config.colmap_threads, config.seed)
    registered = colmap.registered_n
    if registered.sum() < 2:
        logger.warning("COLMAP registered %d image(s): seeding as ACE0 does instead", registered.sum())
        return None
    seconds = time.perf_counter() - start
    record = RoundRecord(0, int(registered.sum()), int(registered.sum()), colmap.focal_px, 0, seconds)
    # No map has scored them yet: the held images are the first round's by being held.
    inliers = np.zeros(len(run.inputs), np.int64)
    head = _fresh_head(colmap.world_to_cam_n44, [int(i) for i in np.flatnonzero(registered)], config.seed * 1000)
    # A round maps the held images to add others; ACE0's rule stops where none is left to add.
    finished = nearly_all(int(registered.sum()), len(run.inputs))
    if finished:
        logger.info("COLMAP registered %d of %d images: no mapping round can add one, on to the final refit",
                    registered.sum(), len(run.inputs))
    return _State(0, head.state_dict(), colmap.world_to_cam_n44, inliers, colmap.focal_px / run.focal_px(1.0),
                  [record], seconds, finished, registered.copy())


def _mapping_round(run: _Reconstruction, state: _State) -> _State:
    config = run.config
    number = state.round + 1
    start = time.perf_counter()
    images = run.registered(state)
    if number == 1 and config.round_one_head == "fresh":
        head = _fresh_head(state.world_to_cam_n44, images, config.seed * 1000 + 100).to(run.device)
    else:
        head = Head(torch.zeros(3)).to(run.device)
        head.load_state_dict(state.head)
    schedule = WarmupCooldown(config.min_lr, config.max_lr, config.warmup_iterations, config.cooldown_iterations,
                              config.round_iterations, config.cooldown_inlier_ratio)
    plan = run.plan(images, state, schedule, ROUND_TAU, 0, config.seed * 1000 + 100 + number,
                    f"round {number} ({len(images)} images)")
    outcome = train_head(head, run.cache, plan, run.device)
    focal_factor = state.focal_factor * outcome.focal_factor
    registration = run.register_all(head, focal_factor, f"round {number} register", held=state.held_poses())
    registered = run.chosen_n(registration.inliers_n, state.held_n)
    seconds = time.perf_counter() - start
    record = RoundRecord(number, len(images), int(registered.sum()), run.focal_px(focal_factor),
                         outcome.iterations, seconds)
    held = f" or held from COLMAP ({int(state.held_n.sum())})" if state.held_n.any() else ""
    logger.info("round %d: %d images mapped in %d iterations; %d of %d above %d inliers%s, focal %.1f px (%.0f s)",
                number, len(images), outcome.iterations, record.registered, len(run.inputs),
                config.registration_confidence, held, record.focal, seconds)
    best_registered = max(r.registered for r in state.history)
    finished = rounds_over(record.registered, best_registered, len(run.inputs), number, config.max_rounds)
    return _State(number, head.state_dict(), registration.world_to_cam_n44, registration.inliers_n,
                  focal_factor, state.history + [record],
                  state.seconds + seconds, finished, state.held_n)


def _fresh_head(world_to_cam_n44: np.ndarray, images: list[int], seed: int) -> Head:
    """A new head centred, as ACE initialises it, on the mean camera centre of `images`."""
    centres = np.stack([np.linalg.inv(world_to_cam_n44[i])[:3, 3] for i in images])
    torch.manual_seed(seed)
    return Head(torch.from_numpy(centres.mean(0)).float())


def _final_refit(run: _Reconstruction, state: _State) -> tuple[Head, float, Registration, int]:
    config = run.config
    images = run.registered(state)
    head = _fresh_head(state.world_to_cam_n44, images, config.seed * 1000 + 999).to(run.device)
    plan = run.plan(images, state, OneCycle(config.final_max_lr, config.final_iterations), None,
                    config.final_pose_wait, config.seed * 1000 + 999, f"final refit ({len(images)} images)")
    outcome = train_head(head, run.cache, plan, run.device)
    focal_factor = state.focal_factor * outcome.focal_factor
    registration = run.register_final(head, focal_factor, state.held_poses())
    return head, focal_factor, registration, outcome.iterations


def reconstruct(
    inputs: ReconstructionInput, out: Path, config: ReconstructConfig
) -> ReconstructionResult:
    """Recover every image's pose and the focal length, write them and the map to `out`."""
    out = Path(out)
    prior, structure = _prior(config)
    _check(inputs, config, prior, out)
    if config.init == "colmap":
        require_pycolmap()
    device = resolve_device(config.device)
    encoder, identity = load_encoder(config.encoder)
    encoder = for_inference(encoder, device)  # frozen: it only predicts
    depth_network = _depth_network(inputs, config, prior, device)
    stamp = None if depth_network is None else depth_network.file_stamp
    work = WorkFolder(out, _fingerprint(inputs, config, identity.sha256, stamp))
    start = time.perf_counter()
    cache = build_feature_cache(inputs, encoder, MappingConfig(), config.augmented_passes,
                                config.samples_per_image, device, config.seed, depth_network)
    run = _Reconstruction(inputs, config, prior, structure, encoder, device, cache)
    saved = work.load(STATE)
    if saved is None:
        state = _colmap_state(run, work.path("colmap"), depth_network, start) if config.init == "colmap" else None
        state = state or _seed_state(run, start)
        work.save(STATE, state.to_payload())
    else:
        state = _State.from_payload(saved)
        logger.info("resuming after round %d (%d images above %d inliers)", state.round,
                    state.history[-1].registered, config.registration_confidence)
    while not state.finished:
        state = _mapping_round(run, state)
        work.save(STATE, state.to_payload())
    final_start = time.perf_counter()
    if run.registered(state):
        head, focal_factor, registration, iterations = _final_refit(run, state)
    else:
        logger.warning("not even the seed image has more than %d inliers (--registration-confidence): nothing to "
                       "map in a round; writing the seed's map and every image's estimated pose. Try the camera's "
                       "--focal, another --seed or more overlapping images", config.registration_confidence)
        head = Head(torch.zeros(3)).to(device)
        head.load_state_dict(state.head)
        focal_factor, iterations = state.focal_factor, 0
        registration = run.register_final(head, focal_factor, state.held_poses())
    held_n = state.held_n.copy()
    held_n[registration.released_positions] = False
    if registration.released:
        logger.warning("%d pose(s) held from COLMAP released: RANSAC on the final map contradicts them "
                       "(--release-held): %s", len(registration.released), ", ".join(
                           f"{inputs.frames[r.position].name} ({r.held_inliers} inliers held, {r.ransac_inliers} "
                           f"at RANSAC's pose {r.apart_deg:.1f} deg / {r.apart_m:.2f} m away)"
                           for r in registration.released))
    final = RoundRecord(state.round + 1, len(run.registered(state)),
                        int(run.chosen_n(registration.inliers_n, held_n).sum()),
                        run.focal_px(focal_factor), iterations, time.perf_counter() - final_start)
    seconds = state.seconds + final.seconds
    history = state.history + [final]
    write_outputs(out, inputs, registration, focal_factor, head, identity, config, history, held_n)
    work.remove()
    registered = int(is_registered(registration.inliers_n, held=held_n).sum())
    result = ReconstructionResult(out, len(inputs), registered, history, final.focal, seconds)
    held = " or held from COLMAP" if state.held_n.any() else ""
    logger.info("%d of %d images registered (more than %d inliers%s); written to %s (%.0f s)", registered,
                len(inputs), PAPER_MIN_CONFIDENCE, held, out, seconds)
    return result
