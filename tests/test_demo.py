import logging

from scrpriors.cli import main


def test_demo_writes_its_report(tmp_path, capsys, caplog):
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--mapping-frames", "2", "--query-frames", "2"]
    args += ["--iterations", "5", "--buffer-size", "5120"]
    with caplog.at_level(logging.INFO):
        assert main(args) == 0
    printed = capsys.readouterr().out
    assert f"report written to {out / 'summary.md'}" in printed
    summary = (out / "summary.md").read_text()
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
