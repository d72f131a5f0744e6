"""The CPU's compute type: bf16 only where the CPU computes it natively."""

import pytest
import torch

from scrpriors import runtime
from scrpriors.nets.encoder import Encoder, for_inference
from scrpriors.runtime import CPU_PRECISION_VARIABLE, autocast_dtype, cpu_compute_dtype, inference_context

CPU = torch.device("cpu")


@pytest.mark.parametrize("native", [True, False])
def test_auto_picks_bf16_only_on_a_cpu_that_computes_it_natively(monkeypatch, native):
    monkeypatch.delenv(CPU_PRECISION_VARIABLE, raising=False)
    monkeypatch.setattr(runtime, "cpu_has_native_bf16", lambda: native)
    assert cpu_compute_dtype() == (torch.bfloat16 if native else torch.float32)
    monkeypatch.setenv(CPU_PRECISION_VARIABLE, "fp32" if native else "bf16")
    assert cpu_compute_dtype() == (torch.float32 if native else torch.bfloat16)
    assert autocast_dtype(torch.device("cuda")) == torch.float16


def test_an_unknown_cpu_precision_is_refused_by_name(monkeypatch):
    monkeypatch.setenv(CPU_PRECISION_VARIABLE, "fp16")
    with pytest.raises(
        ValueError, match="SCRPRIORS_CPU_PRECISION='fp16' is not a CPU precision; use auto, bf16 or fp32"
    ):
        cpu_compute_dtype()


def test_bf16_asked_for_on_a_cpu_without_it_runs_the_plain_layers(monkeypatch):
    """oneDNN's fused bf16 convolution refuses AVX2 CPUs; the encoder must not reach it there."""
    import scrpriors.nets.fused_relu as fused_relu

    monkeypatch.setattr(fused_relu, "cpu_has_native_bf16", lambda: False)
    torch.manual_seed(0)
    image = torch.randn(1, 1, 32, 48)
    encoder = Encoder().eval()
    with torch.no_grad():
        expected = encoder(image)
    monkeypatch.setenv(CPU_PRECISION_VARIABLE, "bf16")
    encoder = for_inference(encoder, CPU)
    assert encoder.conv1.weight.dtype == torch.bfloat16
    with inference_context(CPU):
        features = encoder(image).float()
    assert torch.isfinite(features).all()
    assert (features - expected).abs().mean() < 0.05 * expected.abs().mean()


def test_the_cli_refuses_a_bad_cpu_precision_before_any_work(monkeypatch, tmp_path, capsys):
    from scrpriors.cli import main

    monkeypatch.setenv(CPU_PRECISION_VARIABLE, "half")
    assert main(["synth", str(tmp_path / "rooms"), "--scenes", "1"]) == 2
    assert "SCRPRIORS_CPU_PRECISION='half' is not a CPU precision" in capsys.readouterr().err
    assert not (tmp_path / "rooms").exists()


@pytest.mark.parametrize(("precision", "cuda", "preset"), [("bf16", False, "cpu"), ("fp32", False, "cpu-fp32"),
                                                           ("fp32", True, "paper")])
def test_the_default_preset_follows_the_device_and_the_cpus_compute_type(monkeypatch, precision, cuda, preset):
    """A CPU without bf16 in hardware maps in fp32, 5-7x slower: it gets the shorter budget."""
    from scrpriors.mapping.config import config_from_preset, default_preset
    from scrpriors.sfm.config import config_from_preset as reconstruct_config

    monkeypatch.setenv(CPU_PRECISION_VARIABLE, precision)
    assert default_preset(cuda) == preset
    mapping = config_from_preset(preset)
    assert reconstruct_config(preset).preset == preset, "reconstruct and benchmark take the same name"
    if preset == "cpu-fp32":
        assert mapping.iterations < config_from_preset("cpu").iterations and mapping.short_side == 360
