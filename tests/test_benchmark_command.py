"""`benchmark`: a sweep runs each stage chain, its table is the mean, standard error and
paired difference of the runs' own results, a rerun skips finished runs and resumes an
interrupted one, bad input is refused before anything is written, and Ray gives the local
backend's table."""

import argparse
import csv
import json
import math
import socket
import sys
from pathlib import Path

import numpy as np
import pytest

from scrpriors.benchmark import execute
from scrpriors.benchmark.command import add_benchmark
from scrpriors.benchmark.metrics import METRICS, reconstruction_metrics
from scrpriors.benchmark.report import csv_table, markdown_table
from scrpriors.benchmark.results import summarise
from scrpriors.benchmark.runs import plan_runs
from scrpriors.benchmark.spec import read_spec
from scrpriors.data import load_scene
from scrpriors.data.synthetic.generate import SynthConfig, synthesize_scene
from scrpriors.geometry import invert_pose
from scrpriors.nets.encoder import SHIPPED, SHIPPED_GENERATIONS
from scrpriors.sfm.poses_file import PoseEntry

TINY_MAP = "iterations = 20\nbuffer_size = 4096\nbatch_size = 512\nshort_side = 128\n"
"""A map in seconds: the test checks the sweep, not the map's accuracy."""
SCENE = '[[scenes]]\nname = "room"\npath = "{room}/train"\nquery_path = "{room}/test"\n'


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bench") / "room"
    config = SynthConfig(width=320, height=240, mapping_frames=8, query_frames=4, points=100, layout="rectangle",
                         gaze="inward")
    synthesize_scene(3, folder, config)
    return folder


def _spec(tmp_path, room, text: str):
    path = tmp_path / "spec.toml"
    path.write_text(text.format(room=room) + "\n" + SCENE.format(room=room))
    return path


def _benchmark(*argv: str) -> None:
    """`scrpriors benchmark ARGV`, as cli.main parses and runs it."""
    parser = argparse.ArgumentParser(prog="scrpriors")
    add_benchmark(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["benchmark", *map(str, argv)])
    args.run(args)


def _csv_rows(out):
    with open(out / "results.csv") as handle:
        return list(csv.DictReader(handle))


def _results(out):
    return [json.loads(path.read_text()) for path in sorted((out / "runs").glob("*/result.json"))]


def _mean_and_se(values):
    values = np.asarray(values, dtype=float)
    return values.mean(), values.std(ddof=1) / math.sqrt(len(values))


def test_sweep_tables_its_runs_and_a_rerun_computes_nothing(tmp_path, room, monkeypatch):
    spec = _spec(tmp_path, room, f'''
methods = ["ace", "x2"]
priors = ["none", "laplace-nll"]
seeds = [0, 1]
preset = "cpu"
[method.ace]
{TINY_MAP}
[method.x2]
kind = "ensemble"
clusters = 2
{TINY_MAP}''')
    out = tmp_path / "out"
    _benchmark(spec, "--out", out)

    results = _results(out)
    assert len(results) == 8 and {r["prior"] for r in results} == {"none", "laplace-nll"}
    rows = {(row["method"], row["prior"]): row for row in _csv_rows(out)}
    assert list(rows) == [(m, p) for m in ("ace", "x2") for p in ("none", "laplace-nll")]
    for (method, prior), row in rows.items():
        mine = {r["seed"]: r["metrics"] for r in results if (r["method"], r["prior"]) == (method, prior)}
        baseline = {r["seed"]: r["metrics"] for r in results if (r["method"], r["prior"]) == (method, "none")}
        assert row["seeds"] == "2"
        for key in ("median_cm", "within_10cm5deg", "within_1cm1deg"):
            mean, se = _mean_and_se([mine[seed][key] for seed in (0, 1)])
            assert float(row[key]) == pytest.approx(mean) and float(row[key + "_se"]) == pytest.approx(se)
            if prior == "none":
                assert row[key + "_vs_none"] == ""
            else:
                paired, paired_se = _mean_and_se([mine[seed][key] - baseline[seed][key] for seed in (0, 1)])
                assert float(row[key + "_vs_none"]) == pytest.approx(paired)
                assert float(row[key + "_vs_none_se"]) == pytest.approx(paired_se)
        # An ensemble's heads each predict a depth: evaluate-depth has none to score.
        assert (row["depth_abs_rel"] != "") == (method != "x2")
    assert (out / "accuracy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "results.md").read_text().count("| room |") == 4
    assert not list(out.rglob("*.tmp")), "nothing half-written"

    table = (out / "results.csv").read_text()

    def refuse(*args, **kwargs):
        raise AssertionError("a finished run was computed again")

    monkeypatch.setattr(execute, "map_scene", refuse)
    monkeypatch.setattr(execute, "localize_scene", refuse)
    _benchmark(spec, "--out", out)
    assert (out / "results.csv").read_text() == table


def test_an_interrupted_sweep_resumes_with_the_runs_it_had_not_finished(tmp_path, room, monkeypatch):
    spec = _spec(tmp_path, room, f'methods = ["glace"]\nseeds = [0, 1]\npreset = "cpu"\n[method.glace]\n{TINY_MAP}')
    out = tmp_path / "out"
    calls = {"map": 0, "localize": 0}
    real_map, real_localize = execute.map_scene, execute.localize_scene

    def counted_map(*args):
        calls["map"] += 1
        return real_map(*args)

    def localize_then_stop(*args):
        calls["localize"] += 1
        if calls["localize"] == 2:
            raise KeyboardInterrupt  # the second run is killed after its map was written
        return real_localize(*args)

    monkeypatch.setattr(execute, "map_scene", counted_map)
    monkeypatch.setattr(execute, "localize_scene", localize_then_stop)
    with pytest.raises(KeyboardInterrupt):
        _benchmark(spec, "--out", out)
    assert len(_results(out)) == 1 and not (out / "results.md").exists()
    assert calls == {"map": 2, "localize": 2}

    monkeypatch.setattr(execute, "localize_scene", real_localize)
    _benchmark(spec, "--out", out)
    assert calls["map"] == 2, "neither the finished run nor the written map was computed again"
    assert sorted(r["seed"] for r in _results(out)) == [0, 1]
    assert {r["config"]["head"] for r in _results(out)} == {"glace"}
    assert _csv_rows(out)[0]["seeds"] == "2"


def test_a_reconstruction_run_scores_its_subsampled_images(tmp_path, room):
    spec = _spec(tmp_path, room, '''
methods = ["reconstruct"]
subsample = ["every:2"]
preset = "cpu"
[method.reconstruct]
seed_candidates = 1
seed_iterations = 30
seed_scoring_images = 2
round_iterations = 30
warmup_iterations = 5
cooldown_iterations = 10
final_iterations = 30
final_pose_wait = 5
batch_size = 512
augmented_passes = 1
max_rounds = 1
focal_search = [1.0]''')
    out = tmp_path / "out"
    _benchmark(spec, "--out", out)
    (result,) = _results(out)
    assert result["details"]["images"] == 4, "every other of the 8 mapping frames"
    assert (out / "runs" / result["id"] / "reconstruction" / "poses_final.txt").is_file()
    assert result["subsample"] == "every:2" and "registered_percent" in result["metrics"]
    assert _csv_rows(out)[0]["frames"] == "every:2"


def test_reconstruction_figures_come_from_the_alignment_or_count_failures(room):
    truth = load_scene(room / "train")
    exact = [PoseEntry(f.name, f.cam_to_world, f.intrinsics.fx, 5000) for f in truth.frames]
    metrics = reconstruction_metrics(exact, truth)
    assert set(metrics) <= {m.key for m in METRICS}
    assert metrics["registered_percent"] == 100 and metrics["within_5cm5deg"] == 100
    assert metrics["ate_cm"] == pytest.approx(0, abs=1e-6) and metrics["focal_error_percent"] == pytest.approx(0)
    # Two registered images cannot be aligned: the accuracy counts every image a failure.
    lost = [PoseEntry(e.name, invert_pose(e.cam_to_world), e.focal, 5000 if i < 2 else 0) for i, e in
            enumerate(exact)]
    metrics = reconstruction_metrics(lost, truth)
    assert metrics["registered_percent"] == 25 and metrics["within_5cm5deg"] == 0 and metrics["ate_cm"] is None


def test_table_is_the_mean_standard_error_and_paired_difference_over_seeds():
    def result(prior, seed, value):
        return {"scene": "s", "method": "ace", "subsample": "all", "prior": prior, "seed": seed,
                "metrics": {"within_5cm5deg": value, "depth_abs_rel": None}}

    # laplace-nll's seed 2 has not finished: its difference pairs seeds 0 and 1 only.
    results = [result("none", 0, 50.0), result("none", 1, 60.0), result("none", 2, 70.0),
               result("laplace-nll", 1, 70.0), result("laplace-nll", 0, 55.0)]
    groups = [("s", "ace", "all", "none"), ("s", "ace", "all", "laplace-nll"), ("s", "ace", "all", "diffusion")]
    none, nll = summarise(results, groups)
    assert none.seeds == 3 and none.cells["within_5cm5deg"].value.mean == pytest.approx(60)
    assert none.cells["within_5cm5deg"].value.standard_error == pytest.approx(10 / math.sqrt(3))
    assert none.cells["within_5cm5deg"].versus_baseline is None
    cell = nll.cells["within_5cm5deg"]
    assert (cell.value.mean, cell.value.standard_error) == pytest.approx((62.5, 7.5))
    assert (cell.versus_baseline.mean, cell.versus_baseline.standard_error) == pytest.approx((7.5, 2.5))
    assert set(nll.cells) == {"within_5cm5deg"}, "a figure no run measured is no column"
    assert "| s | ace | all | laplace-nll | 2 | 62.5 ± 7.5 (+7.5 ± 2.5) |" in markdown_table([none, nll], "t")
    rows = list(csv.DictReader(csv_table([none, nll]).splitlines()))
    assert [float(rows[1][k]) for k in ("within_5cm5deg", "within_5cm5deg_vs_none_se")] == [62.5, 2.5]


def test_run_ids_change_with_what_changes_a_result_only(tmp_path):
    def ids(text):
        spec = tmp_path / "spec.toml"
        spec.write_text(text + '\n[[scenes]]\npath = "scene"\n')
        return [run.id for run in plan_runs(read_spec(spec), "cpu")]

    base = 'methods = ["ace", "reconstruct"]\npriors = ["none", "laplace-wd"]\nseeds = [0, 1]\n'
    base += 'subsample = ["all", "every:5"]'
    first = ids(base)
    assert len(set(first)) == len(first) == 16 and first == ids(base)
    assert first[0].startswith("scene_ace_none_all_seed0_")
    assert ids(base + '\ndevice = "cpu"\n[method.ace]\ncheckpoint_seconds = 5') == first, "where it runs is no part"
    changed = ids(base + "\n[method.ace]\niterations = 7")
    assert [a == b for a, b in zip(first, changed, strict=True)] == [r.startswith("scene_reconstruct") for r in first]


def test_run_ids_change_with_the_contents_of_the_weights_they_read(tmp_path, monkeypatch):
    """A run of weights named 'scrpriors' or by a path must not reuse a result of other weights
    under the same name: new shipped weights, or a file trained again in place."""
    def ids(text):
        spec = tmp_path / "spec.toml"
        spec.write_text('methods = ["ace", "reconstruct"]\n' + text + '\n[[scenes]]\npath = "scene"\n')
        return [run.id for run in plan_runs(read_spec(spec), "cpu")]

    weights = tmp_path / "encoder.pt"
    weights.write_bytes(b"first weights")
    named = f'[method.ace]\nencoder = "{weights}"'
    before = ids(named)
    weights.write_bytes(b"weights trained again")  # another size: the digest is cached by size and time
    after = ids(named)
    assert after[0] != before[0] and after[1] == before[1], "only the run that reads the file"
    fitted = tmp_path / "prior.json"
    fitted.write_text("{}")
    laplace = f'priors = ["laplace-nll"]\n[method.ace]\ndepth_prior = "{fitted}"'
    before = ids(laplace)
    fitted.write_text('{"refitted": true}')
    assert ids(laplace)[0] != before[0], "a depth prior fitted again in place"
    shipped = ids("")
    monkeypatch.setitem(SHIPPED_GENERATIONS, SHIPPED, weights)
    assert all(a != b for a, b in zip(ids(""), shipped, strict=True)), "both read the shipped encoder"


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


BAD_SPECS = {
    "missing scene folder": (
        'methods = ["ace"]\n[[scenes]]\npath = "{room}/nowhere"\n', "[[scenes]] nowhere (method ace): ",
        "no such folder",
    ),
    "unknown prior": ('methods = ["ace"]\npriors = ["none", "gaussian"]\n' + SCENE, "priors: unknown prior 'gaussian'",
                      "choose from none, laplace-nll"),
    "unknown method": ('methods = ["acee"]\n' + SCENE, "unknown method 'acee'", "kind = one of those"),
    "unknown option": ('methods = ["ace"]\n[method.ace]\niterationz = 5\n' + SCENE,
                       "[method.ace]: 'iterationz' is not a setting of `scrpriors map`", "did you mean 'iterations'"),
    "option out of range": ('methods = ["ace"]\n[method.ace]\niterations = 0\n' + SCENE,
                            "[method.ace] with prior none: --iterations must be at least 1", "got 0"),
    "option of the wrong type": ('methods = ["ace"]\n[method.ace]\niterations = "many"\n' + SCENE,
                                 "[method.ace]: iterations = 'many'", "expected an integer"),
    "setting of another prior": ('methods = ["ace"]\n[prior.none]\nlaplace_mu = 2.0\n' + SCENE,
                                 "--laplace-mu does not apply to --prior none", "--prior laplace-nll"),
    "missing encoder file": ('methods = ["ace"]\n[method.ace]\nencoder = "{room}/encoder.pt"\n' + SCENE,
                             "[method.ace] encoder: ", "encoder.pt: encoder weights not found"),
    "missing diffusion prior file": ('methods = ["ace"]\npriors = ["diffusion"]\n[prior.diffusion]\n'
                                     'diffusion_prior = "{room}/prior.pt"\n' + SCENE,
                                     "[method.ace] diffusion_prior: ", "prior.pt: diffusion prior not found"),
    "missing depth network file": ('methods = ["ace"]\npriors = ["mono-laplace"]\n[prior.mono-laplace]\n'
                                   'depth_network = "{room}/depth.pt"\n' + SCENE,
                                   "[method.ace] depth_network: ", "depth.pt: depth network not found"),
    "missing depth prior file": ('methods = ["ace"]\npriors = ["laplace-nll"]\n[prior.laplace-nll]\n'
                                 'depth_prior = "{room}/prior.json"\n' + SCENE,
                                 "[method.ace] depth_prior: ", "prior.json: depth prior file not found"),
    "unrecognised layout": ('methods = ["ace"]\n[[scenes]]\npath = "{room}/points.ply"\n',
                            "a file, but not a video file", "--layout ace: an ACE split"),
}


@pytest.mark.parametrize("case", BAD_SPECS)
def test_bad_specs_are_refused_before_anything_is_written(case, tmp_path, room):
    text, *messages = BAD_SPECS[case]
    spec = tmp_path / "spec.toml"
    spec.write_text(text.format(room=room))
    out = tmp_path / "out"
    with pytest.raises(ValueError) as error:
        _benchmark(spec, "--out", out)
    for message in messages:
        assert message in str(error.value)
    assert str(spec) in str(error.value), "the message names the spec"
    assert not out.exists()


def test_a_folder_in_no_layout_is_refused_listing_each_layout_and_what_it_expects(tmp_path, room):
    (tmp_path / "stuff").mkdir()
    (tmp_path / "stuff" / "notes.txt").write_text("not a scene")
    spec = _spec(tmp_path, room, 'methods = ["ace"]').read_text().replace(f'"{room}/train"', f'"{tmp_path}/stuff"')
    (tmp_path / "spec.toml").write_text(spec)
    with pytest.raises(ValueError) as error:
        _benchmark(tmp_path / "spec.toml", "--out", tmp_path / "out")
    message = str(error.value)
    assert "stuff: not a readable scene folder" in message
    for expected in ("--layout ace: an ACE split", "--layout 7scenes: a 7-Scenes scene", "--layout scannet: ScanNet",
                     "--layout colmap: a COLMAP project", "--layout images: a folder of .jpg/.png"):
        assert expected in message
    assert not (tmp_path / "out").exists()


def test_ray_options_are_refused_with_the_local_backend(tmp_path, room):
    spec = _spec(tmp_path, room, 'methods = ["ace"]')
    with pytest.raises(ValueError, match="--address applies to --backend ray only"):
        _benchmark(spec, "--out", tmp_path / "out", "--address", "127.0.0.1:6379")


def test_cuda_without_a_gpu_is_refused_before_anything_is_written(tmp_path, room, monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    spec = _spec(tmp_path, room, 'methods = ["ace"]\ndevice = "cuda"')
    with pytest.raises(ValueError, match='device = "cuda" in the spec, but this machine has no CUDA device'):
        _benchmark(spec, "--out", tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_a_ray_address_that_does_not_answer_is_refused_before_anything_is_written(tmp_path, room):
    pytest.importorskip("ray")
    spec = _spec(tmp_path, room, 'methods = ["ace"]')
    address = f"127.0.0.1:{_free_port()}"
    with pytest.raises(RuntimeError, match=f"--address {address}: no Ray cluster answers there"):
        _benchmark(spec, "--out", tmp_path / "out", "--backend", "ray", "--address", address)
    assert not (tmp_path / "out").exists()


def test_the_ray_backend_without_ray_says_how_to_install_it(tmp_path, room, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails as where it is not installed
    spec = _spec(tmp_path, room, 'methods = ["ace"]')
    with pytest.raises(RuntimeError, match=r'pip install "scrpriors\[ray\]"'):
        _benchmark(spec, "--out", tmp_path / "out", "--backend", "ray")
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_ray_backend_gives_the_local_backends_table(tmp_path, room, monkeypatch):
    ray = pytest.importorskip("ray")
    import torch

    spec = _spec(tmp_path, room, f'methods = ["ace"]\nseeds = [0, 1]\npreset = "cpu"\n[method.ace]\n{TINY_MAP}')
    # One thread in both, so that the same seed computes the same map (Ray gives a task
    # as many threads as the CPUs it reserves).
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _benchmark(spec, "--out", tmp_path / "local")
    finally:
        torch.set_num_threads(threads)
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        _benchmark(spec, "--out", tmp_path / "ray", "--backend", "ray", "--cpus-per-run", "1")
    finally:
        ray.shutdown()
    assert len(_results(tmp_path / "ray")) == 2
    for name in ("results.csv", "results.md"):
        assert (tmp_path / "ray" / name).read_text() == (tmp_path / "local" / name).read_text()


SHIPPED_SPECS = Path(__file__).resolve().parents[1] / "benchmarks" / "specs"


@pytest.mark.parametrize(
    ("name", "runs", "kinds", "priors"),
    [
        ("paper-table1-scannet.toml", 20 * 6, {"reconstruct"}, 6),
        ("paper-7scenes-relocalization.toml", 7 * 2 * 6 * 5, {"ace", "glace"}, 6),
        ("paper-indoor6-relocalization.toml", 6 * 2 * 4 * 5, {"ace", "glace"}, 4),
        ("redkitchen-priors.toml", 2, {"ace"}, 2),
        ("encoders-redkitchen.toml", 2 * 2 * 2, {"ace"}, 1),
    ],
)
def test_shipped_specs_plan_the_papers_tables(name, runs, kinds, priors):
    """Each shipped spec reads as a whole and plans the table it names: scenes x methods x priors x seeds."""
    spec = read_spec(SHIPPED_SPECS / name)
    planned = plan_runs(spec, "cpu")
    assert len(planned) == runs and {r.kind for r in planned} == kinds
    assert len({r.prior for r in planned}) == priors and len({r.id for r in planned}) == runs
    if name.startswith("paper-"):
        assert {r.mapping.preset if r.mapping else r.reconstruct.preset for r in planned} == {"paper"}


def test_the_encoders_specs_pseudo_ground_truth_poses_every_frame_a_few_cm_from_the_datasets_own(data_dir):
    """The SfM poses the encoders spec maps and scores with: all 1000 RedKitchen frames, in the
    dataset's metric frame (aligned to it), and not the dataset's poses under another name."""
    spec = read_spec(SHIPPED_SPECS / "encoders-redkitchen.toml")
    sfm = next(scene for scene in spec.scenes if scene.pose_list is not None)
    dataset = load_scene(data_dir / "7scenes-redkitchen")
    pseudo = load_scene(data_dir / "7scenes-redkitchen", pose_list=sfm.pose_list)
    offsets_m = [np.linalg.norm(a.cam_to_world[:3, 3] - b.cam_to_world[:3, 3])
                 for a, b in zip(pseudo.frames, dataset.frames, strict=True)]
    assert len(offsets_m) == 1000 and 0.01 < np.median(offsets_m) < 0.10
    assert sfm.pose_list == sfm.query_pose_list
