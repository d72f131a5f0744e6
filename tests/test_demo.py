import logging

import pytest

from scrpriors import demo
from scrpriors.cli import main
from scrpriors.demo import DemoConfig, with_machine_defaults


def test_demo_writes_its_report(tmp_path, capsys, caplog):
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--mapping-frames", "2", "--query-frames", "2"]
    args += ["--preset", "cpu-fp32", "--iterations", "5", "--buffer-size", "5120"]
    with caplog.at_level(logging.INFO):
        assert main(args) == 0
    printed = capsys.readouterr().out
    assert f"report written to {out / 'summary.md'}" in printed
    summary = (out / "summary.md").read_text()
    assert "mapped with the `cpu-fp32` preset at 5 iterations" in summary
    assert "| no prior |" in summary and "| rgbd-laplace |" in summary
    assert "mapping-frame depth Abs Rel / Sq Rel" in summary and "query depth Abs Rel / Sq Rel" in summary
    for name in ("error_cdf.png", "trajectories.png", "point_clouds.png", "frame_depth.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
        assert f"]({name})" in summary
    assert len((out / "poses" / "none.txt").read_text().splitlines()) == 2
    assert any("mapping 2 frames" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.INFO):
        assert main(args) == 0, "a second run reuses the scene and maps"
    again = " ".join(r.getMessage() for r in caplog.records)
    assert "rendering" not in again and "mapping 2 frames" not in again


def test_the_demo_maps_its_second_map_with_the_prior_given(tmp_path):
    from scrpriors.mapfile import load_map

    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--mapping-frames", "2", "--query-frames", "2", "--prior", "laplace-nll"]
    assert main([*args, "--preset", "cpu-fp32", "--iterations", "3", "--buffer-size", "5120"]) == 0
    summary = (out / "summary.md").read_text()
    assert "| laplace-nll |" in summary and "| rgbd-laplace |" not in summary
    assert load_map(out / "maps" / "laplace-nll.map.pt").config["prior"] == "laplace-nll"
    assert len((out / "poses" / "laplace-nll.txt").read_text().splitlines()) == 2


@pytest.mark.parametrize(
    ("machine_default", "preset", "iterations"),
    [("cpu-fp32", "cpu-fp32", 1000), ("cpu", "cpu", 2500), ("paper", "cpu", 2500)],
)
def test_the_demo_budget_follows_the_machine(monkeypatch, machine_default, preset, iterations):
    monkeypatch.setattr(demo, "default_preset", lambda cuda_available: machine_default)
    resolved = with_machine_defaults(DemoConfig())
    assert (resolved.preset, resolved.iterations) == (preset, iterations)
    chosen = with_machine_defaults(DemoConfig(preset="cpu", iterations=7))
    assert (chosen.preset, chosen.iterations) == ("cpu", 7), "given settings are kept"


def test_the_demo_refuses_a_preset_it_is_not_measured_with():
    with pytest.raises(ValueError, match="--preset must be one of cpu, cpu-fp32"):
        DemoConfig(preset="paper")
