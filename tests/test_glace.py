"""GLACE heads (global descriptor, position decoder) and ensembles of heads with their gate,
on small real subsets and a small rendered room."""

import math

import numpy as np
import pytest
import torch

from scrpriors.cli import main
from scrpriors.data import load_scene
from scrpriors.data.synthetic.generate import SynthConfig, synthesize_scene
from scrpriors.global_features.descriptor import FILE, POOLED, GlobalDescriptor
from scrpriors.global_features.features_file import names_file, read_features_file, write_features_file
from scrpriors.global_features.pooled import PcaProjection, fit_pca
from scrpriors.localize import localizer
from scrpriors.localize.head_gate import HeadGate, nearest_heads
from scrpriors.localize.localizer import LocalizeConfig, ScenePredictor, head_coordinates, localize_scene, most_inliers
from scrpriors.localize.ransac import PoseEstimate
from scrpriors.mapfile import load_map, save_map
from scrpriors.mapping import trainer
from scrpriors.mapping.clusters import kmeans
from scrpriors.mapping.config import config_from_preset
from scrpriors.mapping.priors import PRIORS
from scrpriors.nets.encoder import EncoderIdentity
from scrpriors.nets.global_input import head_input
from scrpriors.nets.head import GLACE_WIDTH, Head, decode_positions
from scrpriors.runtime import CPU_PRECISION_VARIABLE, inference_context

SMALL = {"buffer_size": 16384, "batch_size": 2048, "iterations": 600}


@pytest.fixture(scope="module")
def kitchen(data_dir):
    """16 frames a third of a second apart: even ones map, odd ones query."""
    frames = load_scene(data_dir / "7scenes-redkitchen", frames="every:10").subset(list(range(16)))
    return frames.subset(list(range(0, 16, 2))), frames.subset(list(range(1, 16, 2)))


@pytest.fixture(scope="module")
def glace_map(kitchen, tmp_path_factory):
    mapping, _ = kitchen
    path = tmp_path_factory.mktemp("glace") / "glace.map.pt"
    config = config_from_preset("cpu", **SMALL, head="glace", decoder_clusters=3)
    trainer.map_scene(mapping, path, config)
    return path


def test_the_position_decoder_outputs_the_softmax_weighted_centres():
    centres_k3 = torch.tensor([[0.0, 0.0, 0.0], [4.0, 0.0, 1.0], [0.0, -3.0, 2.0]])
    head = Head(centres_k3, 1, in_channels=40, width=64)
    logits = {}
    head.fcc.register_forward_hook(lambda module, args, out: logits.setdefault("nk", out))
    with torch.no_grad():
        head.fc3.weight.zero_()
        head.fc3.bias.zero_()  # no offset: the output is the decoded position alone
        out_n3 = head(torch.randn(5, 40))
    weights_nk = torch.exp(logits["nk"]) / torch.exp(logits["nk"]).sum(1, keepdim=True)
    expected_n3 = sum(weights_nk[:, [k]] * centres_k3[k] for k in range(3))
    torch.testing.assert_close(out_n3, expected_n3)
    torch.testing.assert_close(decode_positions(logits["nk"], centres_k3), expected_n3)
    assert not torch.allclose(out_n3, out_n3[:1]), "each feature gets its own position"


def _official_glace_head(clusters: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """A GLACE head as its code saves one (every tensor .half()): the key names, shapes and
    buffer values of ACE's head with GLACE's 768-wide input and layers and its `centers`,
    written out here rather than taken from our Head."""
    shapes = {name: (768, 768) for name in ("res3_conv1", "res3_conv2", "res3_conv3", "0c0", "0c1", "0c2", "fc1",
                                             "fc2")}
    shapes |= {"fcc": (clusters, 768), "fc3": (4, 768)}
    state = {}
    for name, (out, inp) in shapes.items():
        state[f"{name}.weight"] = (torch.randn(out, inp, 1, 1, generator=generator) / inp**0.5).half()
        state[f"{name}.bias"] = (0.1 * torch.randn(out, generator=generator)).half()
    buffers = {"max_scale": 4.0, "min_scale": 0.01, "max_inv_scale": 0.25, "h_beta": math.log(2) / 0.75,
               "min_inv_scale": 100.0}
    state |= {name: torch.tensor([value]).half() for name, value in buffers.items()}
    state["centers"] = torch.randn(1, clusters, 3, 1, 1, generator=generator).half()
    return state


def _glace_forward(state: dict[str, torch.Tensor], x_nc: np.ndarray) -> np.ndarray:
    """GLACE's head computed from the state dict alone (REFERENCE.md, sections 1 and 6)."""
    def layer(name, x, relu=True):
        y = x @ state[f"{name}.weight"].float().numpy()[:, :, 0, 0].T + state[f"{name}.bias"].float().numpy()
        return np.maximum(y, 0) if relu else y

    res = x_nc + layer("res3_conv3", layer("res3_conv2", layer("res3_conv1", x_nc)))
    res = res + layer("0c2", layer("0c1", layer("0c0", res)))
    hidden = layer("fc2", layer("fc1", res))
    logits = layer("fcc", hidden, relu=False)
    weights = np.exp(logits - logits.max(1, keepdims=True))
    weights /= weights.sum(1, keepdims=True)
    origin = weights @ state["centers"].float().numpy().reshape(-1, 3)
    out = layer("fc3", hidden, relu=False)
    h = np.logaddexp(0, (math.log(2) / 0.75) * out[:, 3:]) / (math.log(2) / 0.75) + 0.25
    return out[:, :3] / np.minimum(h, 100.0) + origin


def test_an_official_glace_head_loads_and_predicts_as_glace_computes():
    state = _official_glace_head(50, torch.Generator().manual_seed(0))
    head = Head.from_state_dict(state)
    assert (head.in_channels, head.fc1.weight.shape[0], head.fcc.weight.shape[0]) == (768, GLACE_WIDTH, 50)
    x_nc = torch.randn(64, 768, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        ours = head(x_nc).numpy()
    np.testing.assert_allclose(ours, _glace_forward(state, x_nc.numpy()), rtol=1e-4, atol=1e-4)


def test_the_global_noise_is_applied_in_training_only():
    local_nc = torch.randn(6, 512)
    global_nd = torch.nn.functional.normalize(torch.randn(6, 256), dim=1)
    clean = head_input(local_nc, global_nd)
    torch.testing.assert_close(clean, torch.cat([global_nd, local_nc], 1))
    noisy = head_input(local_nc, global_nd, 0.1, torch.Generator().manual_seed(1))
    assert not torch.allclose(noisy[:, :256], global_nd)
    torch.testing.assert_close(noisy[:, :256].norm(dim=1), torch.ones(6)), "re-normalised"
    torch.testing.assert_close(noisy[:, 256:], local_nc)
    # Test time: the map's head sees the descriptor as it is, on every call.
    head = Head(torch.zeros(3), 1, in_channels=768, width=GLACE_WIDTH).eval()
    features_1chw = local_nc.T.reshape(1, 512, 2, 3)
    with torch.no_grad():
        expected = head(torch.cat([global_nd[:1].expand(6, -1), local_nc], 1)).numpy()
    first = head_coordinates(head, features_1chw, global_nd[0])
    np.testing.assert_array_equal(head_coordinates(head, features_1chw, global_nd[0]), first)
    np.testing.assert_allclose(first, expected, rtol=0.03, atol=0.03)  # bf16 inference


@pytest.mark.parametrize("precision", ["bf16", "fp32"])
@pytest.mark.parametrize("width", [GLACE_WIDTH, 512])
def test_one_images_descriptor_folded_into_the_first_layer_equals_the_concatenated_input(monkeypatch, width, precision):
    monkeypatch.setenv(CPU_PRECISION_VARIABLE, precision)
    torch.manual_seed(0)
    head = Head(torch.randn(4, 3), 1, in_channels=768, width=width).eval()  # 512: the skip is a layer too
    local_nc = torch.randn(50, 512)
    global_d = torch.nn.functional.normalize(torch.randn(256), dim=0)
    with torch.no_grad():
        concatenated = head(torch.cat([global_d.expand(50, -1), local_nc], 1))
        torch.testing.assert_close(head(local_nc, global_d), concatenated)
    # The inference copy (hidden layers in the CPU's compute type) stays within its error of the fp32 head.
    head.for_inference(torch.device("cpu"))
    with inference_context(torch.device("cpu")):
        folded = head(local_nc, global_d)
    assert folded.dtype == torch.float32 and head.fc3.weight.dtype == torch.float32
    tolerance = {"bf16": (0.05, 0.02), "fp32": (1e-4, 1e-4)}[precision]
    torch.testing.assert_close(folded, concatenated, rtol=tolerance[0], atol=tolerance[1])


def test_training_batches_carry_noisy_descriptors_that_a_resumed_run_redraws():
    descriptors_fd = torch.nn.functional.normalize(torch.randn(3, 256), dim=1)
    global_input = trainer._GlobalInput(descriptors_fd, 0.1, seed=0)
    buffer = type("Buffer", (), {"frame_m": torch.tensor([2, 0])})()
    view_b, local_bc = torch.tensor([0, 1, 1]), torch.randn(3, 512)
    rows = global_input.rows(buffer, view_b, local_bc, iteration=7)
    torch.testing.assert_close(rows, global_input.rows(buffer, view_b, local_bc, iteration=7))
    assert not torch.allclose(rows, global_input.rows(buffer, view_b, local_bc, iteration=8))
    frames = buffer.frame_m[view_b]
    cosine = (rows[:, :256] * descriptors_fd[frames]).sum(1)
    assert (cosine > 0.2).all() and (cosine < 0.99).all(), "each row is its own frame's descriptor, perturbed"


def test_a_glace_map_round_trips_through_the_map_file(tmp_path):
    projection = fit_pca(torch.randn(40, 512), dimensions=16)
    descriptor = GlobalDescriptor(POOLED, 16, projection)
    head = Head(torch.randn(4, 3), 1, in_channels=16 + 512, width=GLACE_WIDTH)
    identity = EncoderIdentity("scrpriors", "0" * 64)
    save_map(tmp_path / "g.pt", [head], identity, {"head": "glace"}, global_descriptor=descriptor)
    loaded = load_map(tmp_path / "g.pt")
    features = torch.randn(7, 528)
    rounded = Head(torch.randn(4, 3), 1, in_channels=528, width=GLACE_WIDTH)
    rounded.load_state_dict({k: v.half().float() if "." in k else v for k, v in head.state_dict().items()})
    with torch.no_grad():
        torch.testing.assert_close(loaded.heads[0](features), rounded(features))
    assert torch.equal(loaded.heads[0].centers, head.centers), "the centres stay in fp32"
    pooled = torch.randn(2, 512, 3, 5)
    torch.testing.assert_close(loaded.global_descriptor.from_features(pooled), descriptor.from_features(pooled))
    assert loaded.global_descriptor.dimensions == 16 and loaded.cluster_centres_k3 is None


def test_a_glace_map_with_the_pooled_descriptor_localizes_unseen_frames(kitchen, glace_map, tmp_path):
    _, queries = kitchen
    scene_map = load_map(glace_map)
    assert scene_map.global_descriptor.source == POOLED and scene_map.global_descriptor.dimensions == 7
    assert scene_map.heads[0].centers.shape == (1, 3, 3, 1, 1) and scene_map.heads[0].in_channels == 512 + 7
    assert scene_map.config["head"] == "glace"
    located = localize_scene(glace_map, queries, LocalizeConfig(), tmp_path / "poses.txt")
    assert located.summary.percent_within["10cm/5deg"] >= 50.0
    assert located.summary.median_translation_m < 0.10


def test_a_glace_map_reads_descriptors_from_features_files(kitchen, tmp_path):
    mapping, queries = kitchen
    rng = np.random.default_rng(0)

    def features(count):
        rows = rng.normal(size=(count, 32)).astype(np.float32)
        return rows / np.linalg.norm(rows, axis=1, keepdims=True)

    write_features_file(tmp_path / "mapping.npy", features(len(mapping)), [frame.name for frame in mapping.frames])
    write_features_file(tmp_path / "query.npy", features(len(queries)), [frame.name for frame in queries.frames])
    tiny = {"buffer_size": 4096, "batch_size": 512, "iterations": 20}
    config = config_from_preset("cpu", **tiny, head="glace", global_features=str(tmp_path / "mapping.npy"))
    trainer.map_scene(mapping, tmp_path / "f.map.pt", config)
    assert load_map(tmp_path / "f.map.pt").global_descriptor == GlobalDescriptor(FILE, 32)
    with pytest.raises(ValueError, match="pass the queries' features.npy"):
        localize_scene(tmp_path / "f.map.pt", queries, LocalizeConfig(), tmp_path / "p.txt")
    np.save(tmp_path / "short.npy", features(len(queries) - 1))
    with pytest.raises(ValueError, match="short.npy: 7 rows of global features for 8 images"):
        localize_scene(tmp_path / "f.map.pt", queries, LocalizeConfig(global_features=str(tmp_path / "short.npy")))
    given = LocalizeConfig(global_features=str(tmp_path / "query.npy"))
    located = localize_scene(tmp_path / "f.map.pt", queries, given, tmp_path / "p.txt")
    assert len(located.queries) == len(queries)
    # The mapping images' file given for the queries: as many rows, but other frames.
    with pytest.raises(ValueError, match=r"mapping.npy: row 0 holds the features of .*, but the scene's frame 0 is"):
        localize_scene(tmp_path / "f.map.pt", queries, LocalizeConfig(global_features=str(tmp_path / "mapping.npy")))


@pytest.mark.parametrize(
    ("rows", "width", "make", "message"),
    [
        (5, None, lambda: np.eye(4, 8, dtype=np.float32), "4 rows of global features for 5 images"),
        (4, 16, lambda: np.eye(4, 8, dtype=np.float32), "are 8-d, but the map was trained on 16-d"),
        (4, None, lambda: 2 * np.eye(4, 8, dtype=np.float32), "must be L2-normalised; row 0 has norm 2"),
        (4, None, lambda: np.where(np.eye(4, 8) > 0, np.nan, 0).astype(np.float32), "row 0 .* holds NaN"),
        (4, None, lambda: np.ones(4, np.float32), "must be a 2-D array"),
    ],
)
def test_bad_features_files_are_refused_with_their_name(tmp_path, rows, width, make, message):
    path = tmp_path / "features.npy"
    np.save(path, make())
    with pytest.raises(ValueError, match=f"features.npy: .*{message}|features.npy: {message}"):
        read_features_file(path, [f"frame-{i}.png" for i in range(rows)], width)


def _unit_rows(count: int, seed: int = 0) -> np.ndarray:
    rows = np.random.default_rng(seed).normal(size=(count, 8)).astype(np.float32)
    return rows / np.linalg.norm(rows, axis=1, keepdims=True)


def test_features_rows_in_another_order_than_the_frames_are_refused_naming_the_file(tmp_path, caplog):
    frames = [f"frame-{i:06d}.color.png" for i in range(4)]
    path = tmp_path / "features.npy"
    assert names_file(path) == tmp_path / "features.names.txt"
    write_features_file(path, _unit_rows(4), frames)
    np.testing.assert_array_equal(read_features_file(path, frames), _unit_rows(4))
    swapped = [frames[1], frames[0], *frames[2:]]
    refused = r"features.npy: row 0 holds the features of frame-000000.color.png \(as features.names.txt says\)"
    with pytest.raises(ValueError, match=refused + ", but the scene's frame 0 is frame-000001.color.png"):
        read_features_file(path, swapped)
    names_file(path).write_text("".join(f"{name}\n" for name in frames[:3]))
    with pytest.raises(ValueError, match="features.names.txt: 3 frame names for the 4 rows of features.npy"):
        read_features_file(path, frames)
    # GLACE's own files have no names: read in the scene's order, with a warning that says so.
    names_file(path).unlink()
    with caplog.at_level("WARNING"):
        np.testing.assert_array_equal(read_features_file(path, swapped), _unit_rows(4))
    assert "features.npy: no features.names.txt beside it, so the order of its rows cannot be checked" in caplog.text


def test_a_bad_features_file_stops_mapping_before_any_work(kitchen, tmp_path):
    mapping, _ = kitchen
    with pytest.raises(FileNotFoundError, match="missing.npy: global features file not found"):
        config = config_from_preset("cpu", head="glace", global_features=str(tmp_path / "missing.npy"))
        trainer.map_scene(mapping, tmp_path / "m.pt", config)
    np.save(tmp_path / "wrong.npy", np.eye(3, 8, dtype=np.float32))
    with pytest.raises(ValueError, match="wrong.npy: 3 rows of global features for 8 images"):
        config = config_from_preset("cpu", head="glace", global_features=str(tmp_path / "wrong.npy"))
        trainer.map_scene(mapping, tmp_path / "m.pt", config)
    names = [frame.name for frame in mapping.frames]
    write_features_file(tmp_path / "reversed.npy", np.eye(8, dtype=np.float32), names[::-1])
    with pytest.raises(ValueError, match=f"reversed.npy: row 0 holds the features of {names[-1]}"):
        config = config_from_preset("cpu", head="glace", global_features=str(tmp_path / "reversed.npy"))
        trainer.map_scene(mapping, tmp_path / "m.pt", config)
    assert not (tmp_path / "m.pt.work").exists()


def test_glace_options_without_a_glace_head_are_refused(tmp_path, capsys):
    with pytest.raises(ValueError, match="--decoder-clusters applies to GLACE maps only; add --head glace"):
        config_from_preset("cpu", decoder_clusters=4)
    with pytest.raises(ValueError, match="--global-features applies to GLACE maps only"):
        config_from_preset("cpu", global_features="f.npy")
    with pytest.raises(ValueError, match="--global-noise applies to GLACE maps only; add --head glace"):
        config_from_preset("cpu", global_noise=0.2)
    assert config_from_preset("cpu", head="glace", global_noise=0.2).global_noise == 0.2
    # Refused before the scene is read: the missing scene folder goes unmentioned.
    from scrpriors.cli import main

    assert main(["map", str(tmp_path / "nowhere"), str(tmp_path / "m.map.pt"), "--global-noise", "0"]) == 2
    assert "--global-noise applies to GLACE maps only; add --head glace" in capsys.readouterr().err
    assert not (tmp_path / "m.map.pt.work").exists()


def test_kmeans_separates_camera_groups_and_refuses_more_clusters_than_cameras():
    rng = np.random.default_rng(0)
    groups = [rng.normal(centre, 0.1, (20, 3)) for centre in ([0, 0, 0], [5, 0, 0], [0, 5, 0])]
    centres_k3, labels_n = kmeans(np.concatenate(groups), 3, seed=1)
    assert sorted(np.bincount(labels_n).tolist()) == [20, 20, 20]
    assert all(len(set(labels_n[i * 20 : (i + 1) * 20])) == 1 for i in range(3))
    np.testing.assert_allclose(np.sort(np.abs(centres_k3).max(1)), [0.0, 5.0, 5.0], atol=0.1)
    with pytest.raises(ValueError, match="cannot form 61 clusters from 60 cameras"):
        kmeans(np.concatenate(groups), 61)


def test_the_ensemble_keeps_the_pose_with_most_inliers():
    poses = [np.eye(4) * (i + 1) for i in range(3)]
    estimates = [PoseEstimate(poses[0], 40), PoseEstimate(poses[1], 95), PoseEstimate(poses[2], 95)]
    assert most_inliers(estimates) is estimates[1], "the most inliers; the first head on a tie"


def test_the_gate_runs_the_heads_of_the_clusters_nearest_the_query():
    head_f = torch.tensor([0, 0, 1, 1, 2, 2])
    similarity_f = torch.tensor([0.1, 0.2, 0.9, 0.8, 0.85, 0.0])  # nearest: images 2, 4, 3, 1, 0, 5
    assert nearest_heads(similarity_f, head_f, heads=1) == [1]
    assert nearest_heads(similarity_f, head_f, heads=2) == [1, 2], "image 4 (head 2) is nearer than image 3"
    assert nearest_heads(similarity_f, head_f, heads=3) == [1, 2, 0]
    assert nearest_heads(similarity_f, head_f, heads=5) == [1, 2, 0], "never more heads than the map has"
    # A cluster border: the second head runs even where the few nearest images are all the first's.
    border_f = torch.tensor([0.5, 0.6, 0.95, 0.94, 0.93, 0.0])
    assert nearest_heads(border_f, torch.tensor([0, 0, 1, 1, 1, 2]), heads=2) == [1, 0]
    # The query's descriptor comes from its encoder features: pooled, projected, normalised.
    rows_fd = torch.eye(8)[:6]
    first_eight = PcaProjection(torch.zeros(512), torch.eye(512)[:, :8])
    gate = HeadGate(GlobalDescriptor(POOLED, 8, first_eight), rows_fd, head_f)
    features_1chw = torch.zeros(1, 512, 2, 3)
    features_1chw[0, :8] = (rows_fd[3] + 0.5 * rows_fd[4])[:, None, None]  # nearest image 3, then image 4
    assert gate.choose(features_1chw, heads=1) == [1]
    assert gate.choose(features_1chw, heads=2) == [1, 2]


def test_a_saved_ensemble_map_round_trips_its_gate_with_fp16_descriptors(tmp_path):
    pooled_fc = torch.randn(40, 512, generator=torch.Generator().manual_seed(0))
    projection = fit_pca(pooled_fc, dimensions=16)
    head_f = torch.tensor([0] * 25 + [1] * 15)
    gate = HeadGate(GlobalDescriptor(POOLED, 16, projection), projection(pooled_fc), head_f)
    heads = [Head(torch.randn(3), 1), Head(torch.randn(3), 1)]
    identity = EncoderIdentity("scrpriors", "0" * 64)
    save_map(tmp_path / "x2.pt", heads, identity, {}, cluster_centres_k3=np.zeros((2, 3)), gate=gate)
    stored = torch.load(tmp_path / "x2.pt", weights_only=True)
    assert stored["version"] == 3 and stored["gate"]["rows"].dtype == torch.float16
    loaded = load_map(tmp_path / "x2.pt").gate
    torch.testing.assert_close(loaded.rows_fd, gate.rows_fd, rtol=0, atol=1e-3)
    assert torch.equal(loaded.head_f, head_f)
    image_30 = pooled_fc[30].view(1, 512, 1, 1).expand(1, 512, 2, 2)  # its nearest mapping image is itself
    torch.testing.assert_close(loaded.descriptor.from_features(image_30), gate.rows_fd[30:31])
    assert loaded.choose(image_30, heads=1) == [1]


@pytest.fixture(scope="module")
def room_ensemble(tmp_path_factory):
    """A 2-head ensemble of 12 rendered 320x240 images, mapped briefly, and those images."""
    folder = tmp_path_factory.mktemp("room")
    rendering = SynthConfig(mapping_frames=12, query_frames=0, points=100, layout="rectangle", gaze="inward")
    mapping = load_scene(synthesize_scene(7, folder / "scene", rendering).mapping)
    tiny = {"buffer_size": 4096, "batch_size": 512, "iterations": 40, "short_side": 240}
    config = config_from_preset("cpu", **tiny, clusters=2)
    return mapping, trainer.map_scene(mapping, folder / "x2.map.pt", config).map_path


def _record_heads_and_ransac(monkeypatch) -> tuple[list[torch.Tensor], list[PoseEstimate]]:
    """The mean of every head `localize` runs and every RANSAC estimate it makes, in order."""
    means, estimates = [], []
    run_head, solve = localizer.head_coordinates, localizer.estimate_pose

    def head_coordinates_recorded(head, *args):
        means.append(head.mean.view(3).clone())
        return run_head(head, *args)

    def estimate_pose_recorded(*args):
        estimates.append(solve(*args))
        return estimates[-1]

    monkeypatch.setattr(localizer, "head_coordinates", head_coordinates_recorded)
    monkeypatch.setattr(localizer, "estimate_pose", estimate_pose_recorded)
    return means, estimates


def test_a_mapping_frames_stored_descriptor_is_the_one_localize_computes_for_it(room_ensemble):
    """Mapping stores each frame's pooled descriptor (a GLACE head's input, an ensemble's gate
    rows); a query computes its own from its encoder features: the same image must give the
    same descriptor, or the gate and a GLACE head see another image than mapping did."""
    mapping, path = room_ensemble
    predictor = ScenePredictor(path)
    gate = predictor.scene_map.gate
    computed_fd = torch.cat([gate.descriptor.from_features(predictor.features(f)[0]).cpu() for f in mapping.frames])
    torch.testing.assert_close(computed_fd, gate.rows_fd, rtol=0, atol=2e-3)  # rows stored in fp16


def test_a_gated_ensemble_runs_only_the_heads_of_each_querys_nearest_images(room_ensemble, monkeypatch):
    mapping, path = room_ensemble
    scene_map = load_map(path)
    labels_f = kmeans(mapping.camera_centres_n3(), 2, scene_map.config["seed"])[1]
    assert scene_map.gate.head_f.tolist() == labels_f.tolist(), "each mapping image is its cluster's head's"
    assert scene_map.gate.rows_fd.shape == (12, 11)  # the PCA of 12 images keeps 11 directions
    # Queries: two mapping images of each cluster, whose nearest mapping image is themselves.
    picked = [int(i) for head in (0, 1) for i in np.flatnonzero(labels_f == head)[:2]]
    queries, own = mapping.subset(picked), [(int(labels_f[i]),) for i in picked]
    means, estimates = _record_heads_and_ransac(monkeypatch)
    gated = localize_scene(path, queries, LocalizeConfig(gate_heads=1))
    assert len(means) == len(estimates) == 4, "one head and one RANSAC per query"
    assert [query.heads for query in gated.queries] == own
    for mean_3, (head,) in zip(means, own, strict=True):  # the head that ran is the query's cluster's
        torch.testing.assert_close(mean_3, scene_map.heads[head].mean.view(3))
    means.clear()
    estimates.clear()
    every = localize_scene(path, queries, LocalizeConfig(gate_heads=0))
    assert len(means) == len(estimates) == 8 and all(query.heads == (0, 1) for query in every.queries)
    for index, (query, (head,)) in enumerate(zip(gated.queries, own, strict=True)):
        chosen = estimates[2 * index + head]
        assert query.inliers == chosen.inliers, "the gated pose is the chosen head's, as every head computes it"
        np.testing.assert_array_equal(query.cam_to_world, chosen.cam_to_world)


def test_localize_takes_the_gate_heads_option(room_ensemble, tmp_path, monkeypatch):
    mapping, path = room_ensemble
    means, _ = _record_heads_and_ransac(monkeypatch)
    # 4 queries of the 2-head ensemble: the gate runs one head each, 0 runs both.
    for gate_heads, heads_run in (("1", 4), ("0", 8)):
        means.clear()
        poses = tmp_path / f"gate-{gate_heads}.txt"
        args = ["localize", str(path), str(mapping.root), "--frames", "every:3", "--gate-heads", gate_heads,
                "--poses-out", str(poses)]
        assert main(args) == 0
        assert len(poses.read_text().splitlines()) == 4
        assert len(means) == heads_run, f"--gate-heads {gate_heads}: heads run over the 4 queries"


def test_an_ensemble_map_from_before_the_gate_runs_every_head(room_ensemble, tmp_path, monkeypatch, caplog):
    mapping, path = room_ensemble
    payload = torch.load(path, weights_only=True)
    del payload["gate"]
    torch.save(payload | {"version": 2}, tmp_path / "v2.map.pt")
    assert load_map(tmp_path / "v2.map.pt").gate is None
    means, estimates = _record_heads_and_ransac(monkeypatch)
    with caplog.at_level("WARNING"):
        located = localize_scene(tmp_path / "v2.map.pt", mapping.subset([0, 11]), LocalizeConfig(gate_heads=1))
    assert len(means) == len(estimates) == 4 and all(query.heads == (0, 1) for query in located.queries)
    assert "v2.map.pt: this ensemble map has no gate" in caplog.text


def test_an_ensemble_localizes_with_its_good_head_beside_a_broken_one(kitchen, tmp_path):
    mapping, queries = kitchen
    config = config_from_preset("cpu", **SMALL)
    good = trainer.map_scene(mapping, tmp_path / "good.map.pt", config).map_path
    alone = localize_scene(good, queries, LocalizeConfig(), None)
    scene_map = load_map(good)
    broken = Head(torch.tensor([30.0, -30.0, 30.0]), 1)  # an untrained head, 50 m away
    for heads in ([broken, scene_map.heads[0]], [scene_map.heads[0], broken]):
        save_map(tmp_path / "pair.map.pt", heads, scene_map.encoder, scene_map.config)
        paired = localize_scene(tmp_path / "pair.map.pt", queries, LocalizeConfig(), None)
        for one, two in zip(alone.queries, paired.queries, strict=True):
            np.testing.assert_allclose(two.cam_to_world, one.cam_to_world)
            assert two.inliers == one.inliers
    with pytest.raises(ValueError, match="ensemble"):
        ScenePredictor(tmp_path / "pair.map.pt").predict(queries.frames[0])


def test_an_ensemble_maps_one_head_per_camera_cluster(kitchen, tmp_path):
    mapping, queries = kitchen
    config = config_from_preset("cpu", **SMALL, clusters=2)
    result = trainer.map_scene(mapping, tmp_path / "x2.map.pt", config)
    assert result.iterations == 2 * SMALL["iterations"] and not (tmp_path / "x2.map.pt.work").exists()
    scene_map = load_map(result.map_path)
    assert len(scene_map.heads) == 2 and scene_map.cluster_centres_k3.shape == (2, 3)
    means = np.stack([head.mean.view(3).numpy() for head in scene_map.heads])
    nearest = np.linalg.norm(means[:, None] - scene_map.cluster_centres_k3[None], axis=2).argmin(1)
    assert sorted(nearest.tolist()) == [0, 1], "each head is centred on its own cluster's cameras"
    located = localize_scene(result.map_path, queries, LocalizeConfig(), None)
    assert located.summary.median_translation_m < 0.15


def test_an_ensemble_with_a_cluster_of_one_camera_is_refused(kitchen, tmp_path):
    mapping, _ = kitchen
    with pytest.raises(
        ValueError, match="--clusters 8: the clusters of .* hold 1, 1, .* frames; each needs at least 2"
    ):
        trainer.map_scene(mapping, tmp_path / "m.pt", config_from_preset("cpu", clusters=8))
    assert not (tmp_path / "m.pt.work").exists()
    with pytest.raises(ValueError, match="--decoder-clusters 9: a head maps 8 cameras; choose at most 8"):
        trainer.map_scene(mapping, tmp_path / "m.pt", config_from_preset("cpu", head="glace", decoder_clusters=9))
    assert not (tmp_path / "m.pt.work").exists()


@pytest.mark.parametrize("prior", [name for name in PRIORS if name != "none"])
@pytest.mark.parametrize("architecture", [{"head": "glace", "decoder_clusters": 2}, {"clusters": 2}])
def test_every_prior_maps_with_glace_and_with_an_ensemble(kitchen, tmp_path, monkeypatch, prior, architecture):
    mapping, _ = kitchen
    tiny = {"buffer_size": 4096, "batch_size": 512, "iterations": 24}
    config = config_from_preset("cpu", **tiny, **architecture, prior=prior)
    prior_terms = []
    original = trainer.mapping_loss

    def recorded(batch, structure, used_prior):
        prior_terms.append(float(used_prior.loss(batch).detach()))
        return original(batch, structure, used_prior)

    monkeypatch.setattr(trainer, "mapping_loss", recorded)
    trainer.map_scene(mapping, tmp_path / "m.pt", config)
    assert any(term != 0 for term in prior_terms), f"the {prior} prior took part in training"
    heads = load_map(tmp_path / "m.pt").heads
    assert all(torch.isfinite(p).all() for head in heads for p in head.parameters())


def test_the_cli_maps_and_localizes_glace_with_features_files_and_ensembles(data_dir, tmp_path):
    from scrpriors.cli import main

    scene = str(data_dir / "7scenes-redkitchen")
    tiny = ["--frames", "every:250", "--buffer-size", "4096", "--batch-size", "512", "--iterations", "10"]
    rows = np.linalg.qr(np.random.default_rng(0).normal(size=(16, 16)))[0][:4].astype(np.float32)
    np.save(tmp_path / "features.npy", rows)
    glace = ["--head", "glace", "--global-features", str(tmp_path / "features.npy")]
    glace += ["--decoder-clusters", "2", "--global-noise", "0.05", "--head-width", "64"]
    assert main(["map", scene, str(tmp_path / "g.pt"), *tiny, *glace]) == 0
    recorded = load_map(tmp_path / "g.pt")
    assert recorded.global_descriptor == GlobalDescriptor(FILE, 16) and recorded.config["global_noise"] == 0.05
    assert recorded.heads[0].centers.shape[1] == 2
    narrow = recorded.heads[0]
    assert narrow.fc1.weight.shape[:2] == (64, 64) and narrow.head_skip.weight.shape[1] == 16 + 512
    query = ["--frames", "every:250", "--global-features", str(tmp_path / "features.npy")]
    assert main(["localize", str(tmp_path / "g.pt"), scene, *query, "--poses-out", str(tmp_path / "g.txt")]) == 0
    assert len((tmp_path / "g.txt").read_text().splitlines()) == 4
    ensemble = ["--frames", "every:100", *tiny[2:], "--clusters", "2"]
    assert main(["map", scene, str(tmp_path / "x2.pt"), *ensemble]) == 0
    assert len(load_map(tmp_path / "x2.pt").heads) == 2
    located = ["--frames", "every:250", "--poses-out", str(tmp_path / "x.txt")]
    assert main(["localize", str(tmp_path / "x2.pt"), scene, *located]) == 0
