import pytest
import torch
from torch import nn

from scrpriors.mapfile import load_map, save_map
from scrpriors.nets.encoder import (
    SHIPPED,
    Encoder,
    EncoderIdentity,
    load_encoder,
    load_recorded_encoder,
    weights_digest,
)
from scrpriors.nets.head import Head
from scrpriors.runtime import CPU_PRECISION_VARIABLE, CPU_PRECISIONS, cpu_has_native_bf16, inference_context

OFFICIAL_ENCODER_SHAPES = {
    "conv1": (32, 1, 3, 3),
    "conv2": (64, 32, 3, 3),
    "conv3": (128, 64, 3, 3),
    "conv4": (256, 128, 3, 3),
    "res1_conv1": (256, 256, 3, 3),
    "res1_conv2": (256, 256, 1, 1),
    "res1_conv3": (256, 256, 3, 3),
    "res2_conv1": (512, 256, 3, 3),
    "res2_conv2": (512, 512, 1, 1),
    "res2_conv3": (512, 512, 3, 3),
    "res2_skip": (512, 256, 1, 1),
}


def official_head_state(blocks: int = 1) -> dict[str, torch.Tensor]:
    """A state dict laid out as ACE saves heads: 1x1 conv weights, fp16, with its buffers."""
    torch.manual_seed(0)
    names = ["res3_conv1", "res3_conv2", "res3_conv3"]
    names += [f"{b}c{i}" for b in range(blocks) for i in range(3)] + ["fc1", "fc2", "fc3"]
    state = {}
    for name in names:
        out_channels = 4 if name == "fc3" else 512
        conv = nn.Conv2d(512, out_channels, 1)
        state[f"{name}.weight"], state[f"{name}.bias"] = conv.weight.detach(), conv.bias.detach()
    state |= {
        "max_scale": torch.tensor([4.0]),
        "min_scale": torch.tensor([0.01]),
        "max_inv_scale": torch.tensor([0.25]),
        "min_inv_scale": torch.tensor([100.0]),
        "h_beta": torch.tensor([0.6931471805599453 / 0.75]),
        "mean": torch.tensor([1.0, 2.0, 3.0]).view(1, 3, 1, 1),
    }
    return {k: v.half() for k, v in state.items()}


def conv_head_reference(state, features_bchw):
    """ACE's forward pass written with 1x1 convolutions, to check the linear version."""
    s = {k: v.float() for k, v in state.items()}
    conv = lambda x, n: nn.functional.conv2d(x, s[f"{n}.weight"], s[f"{n}.bias"])  # noqa: E731
    relu = torch.relu
    x = relu(conv(relu(conv(relu(conv(features_bchw, "res3_conv1")), "res3_conv2")), "res3_conv3"))
    res = features_bchw + x
    x = relu(conv(relu(conv(relu(conv(res, "0c0")), "0c1")), "0c2"))
    res = res + x
    out = conv(relu(conv(relu(conv(res, "fc1")), "fc2")), "fc3")
    h = nn.functional.softplus(out[:, 3:], beta=float(s["h_beta"])) + 0.25
    return out[:, :3] / h.clamp(max=100.0) + s["mean"]


def test_encoder_has_the_official_keys_and_shapes():
    state = Encoder().state_dict()
    expected = {f"{n}.weight": shape for n, shape in OFFICIAL_ENCODER_SHAPES.items()}
    expected |= {f"{n}.bias": (shape[0],) for n, shape in OFFICIAL_ENCODER_SHAPES.items()}
    assert {k: tuple(v.shape) for k, v in state.items()} == expected


def test_encoder_output_stride_and_official_file_loads(tmp_path):
    official = {k: v.clone() for k, v in Encoder().state_dict().items()}
    path = tmp_path / "ace_encoder_pretrained.pt"
    torch.save(official, path)
    encoder, identity = load_encoder(path)
    assert identity.source == str(path)
    assert torch.equal(encoder.conv1.weight, official["conv1.weight"])
    with torch.no_grad():
        assert encoder(torch.zeros(1, 1, 480, 640)).shape == (1, 512, 60, 80)


def test_official_head_state_dict_loads_and_matches_conv_forward():
    state = official_head_state()
    head = Head.from_state_dict(state)
    assert set(head.state_dict()) == set(state)
    assert all(head.state_dict()[k].shape == v.shape for k, v in state.items())
    features = torch.randn(2, 512, 3, 4)
    with torch.no_grad():
        torch.testing.assert_close(
            head.predict_map(features), conv_head_reference(state, features), atol=1e-4, rtol=1e-4
        )


@pytest.mark.parametrize("precision", ["bf16", "fp32"])
def test_the_inference_copy_of_a_head_predicts_what_the_trained_head_does(monkeypatch, precision):
    monkeypatch.setenv(CPU_PRECISION_VARIABLE, precision)
    state = official_head_state()
    features = torch.randn(1, 512, 6, 8)
    with torch.no_grad():
        expected = conv_head_reference(state, features)
    head = Head.from_state_dict(state).for_inference(torch.device("cpu"))  # bf16: fused layers where native
    assert head.fc1.weight.dtype == CPU_PRECISIONS[precision] and head.fc3.weight.dtype == torch.float32
    with inference_context(torch.device("cpu")):
        predicted = head.predict_map(features)
    assert predicted.dtype == torch.float32
    tolerance = 0.02 if precision == "bf16" else 1e-4
    torch.testing.assert_close(predicted, expected, atol=tolerance, rtol=tolerance)


def test_map_file_round_trip_and_bare_ace_head(tmp_path):
    head = Head.from_state_dict(official_head_state())
    _, identity = load_encoder("random:3")
    path = save_map(tmp_path / "scene.map.pt", [head], identity, {"prior": "none"})
    loaded = load_map(path)
    assert loaded.encoder == identity and loaded.config == {"prior": "none"}
    features = torch.randn(5, 512)
    with torch.no_grad():
        torch.testing.assert_close(loaded.heads[0](features), head(features))
    bare = tmp_path / "ace_head.pt"
    torch.save(official_head_state(), bare)
    assert load_map(bare).encoder is None


def test_dense_sift_is_a_stride_8_feature_map_that_follows_the_image():
    import numpy as np

    from scrpriors.nets.image_input import normalise

    encoder, identity = load_encoder("dense-sift")
    assert identity.source == "dense-sift"
    gray = np.random.default_rng(0).random((48, 64)).astype(np.float32)
    gray = np.kron(gray, np.ones((4, 4), np.float32))  # blobs, not pixel noise
    features = encoder(normalise(gray))[0, :, 8:-8]
    shifted = encoder(normalise(np.roll(gray, 8, axis=1)))[0, :, 8:-8]
    assert features.shape[0] == 512 and encoder(normalise(gray)).shape[2:] == (24, 32)
    same_place = (shifted[:, :, 9:-8] - features[:, :, 8:-9]).abs()
    assert same_place[:256].max() < 1e-4  # the fine scales see nothing of the wrapped border
    other_place = (shifted[:256, :, 9:-8] - features[:256, :, 9:-8]).abs()
    assert same_place.mean() < 0.05 < other_place.mean()


def test_shipped_encoder_loads_by_name():
    from scrpriors.nets.encoder import SHIPPED_WEIGHTS

    encoder, identity = load_encoder(SHIPPED)
    assert identity.source == SHIPPED and SHIPPED_WEIGHTS.stat().st_size <= 12 * 2**20
    assert encoder(torch.zeros(1, 1, 16, 16)).shape == (1, 512, 2, 2)


def test_a_map_of_the_first_shipped_encoder_finds_it_by_its_digest():
    """Maps made before the encoder changed record 'scrpriors' and the old digest: they must
    still localize with the weights they were trained on, and a digest no generation has is
    refused, naming it."""
    first, current = load_encoder("scrpriors-v1")[1], load_encoder(SHIPPED)[1]
    assert first.source == "scrpriors-v1" and first.sha256 != current.sha256
    assert first.sha256.startswith("a543847f"), "the weights every map made before 2026-12-25 records"
    assert weights_digest(load_recorded_encoder(EncoderIdentity(SHIPPED, first.sha256))) == first.sha256
    assert weights_digest(load_recorded_encoder(current)) == current.sha256
    with pytest.raises(ValueError, match=r"no shipped encoder \(scrpriors, scrpriors-v1\) has .* 000000000000"):
        load_recorded_encoder(EncoderIdentity(SHIPPED, "0" * 64))


def test_localize_uses_the_encoder_an_old_map_records_and_names_a_wrong_override(tmp_path):
    from scrpriors.localize.localizer import ScenePredictor

    first = load_encoder("scrpriors-v1")[1]
    save_map(tmp_path / "old.map.pt", [Head(torch.zeros(3), 1)], EncoderIdentity(SHIPPED, first.sha256), {})
    ScenePredictor(tmp_path / "old.map.pt", device="cpu")
    with pytest.raises(ValueError, match=r"--encoder scrpriors \(digest .*leave out --encoder"):
        ScenePredictor(tmp_path / "old.map.pt", SHIPPED, device="cpu")


def _layers(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, nn.Conv2d, torch.Tensor]:
    """Inputs, weights and bias of a linear layer, and a convolution with its input."""
    generator = torch.Generator().manual_seed(seed)
    x_nc, weight_oc, bias_o = (torch.randn(*shape, generator=generator) for shape in ((37, 64), (48, 64), (48,)))
    torch.manual_seed(seed)
    conv = nn.Conv2d(16, 24, 3, stride=2, padding=1)
    return x_nc, weight_oc, bias_o, conv, torch.randn(2, 16, 9, 13, generator=generator)


def test_the_fused_ops_take_their_arguments_as_called_here():
    """The fused calls' argument convention, checked in fp32, which every oneDNN build runs
    (the bf16 calls need a CPU with native bf16; see the next test)."""
    from scrpriors.nets.fused_relu import _FusedOp

    linear, conv_op = _FusedOp("_linear_pointwise"), _FusedOp("_convolution_pointwise")
    if linear.op is None or conv_op.op is None:
        pytest.skip("this PyTorch build has no oneDNN fused ops; the plain layers always run")
    x_nc, weight_oc, bias_o, conv, x_bchw = _layers()
    with torch.no_grad():
        fused = linear(x_nc, weight_oc, bias_o, "relu", [], "")
        torch.testing.assert_close(fused, torch.relu(nn.functional.linear(x_nc, weight_oc, bias_o)))
        geometry = list(conv.padding), list(conv.stride), list(conv.dilation), conv.groups
        fused = conv_op(x_bchw, conv.weight, conv.bias, *geometry, "relu", [], "")
        torch.testing.assert_close(fused, torch.relu(conv(x_bchw)))


@pytest.mark.skipif(
    not cpu_has_native_bf16(),
    reason="no native bf16 on this CPU: oneDNN refuses the fused bf16 ops here, and they never run",
)
def test_the_fused_bf16_layers_compute_what_the_plain_ones_do():
    from scrpriors.nets import fused_relu

    x_nc, weight_oc, bias_o, conv, x_bchw = _layers()
    with torch.no_grad():
        expected_linear = torch.relu(nn.functional.linear(x_nc, weight_oc, bias_o))
        expected_conv = torch.relu(conv(x_bchw))
        linear = fused_relu.linear_relu(x_nc, weight_oc.bfloat16(), bias_o)
        convolved = fused_relu.conv_relu(conv.bfloat16(), x_bchw)
    assert fused_relu._LINEAR.op is not None and fused_relu._CONV.op is not None, "the fused ops ran"
    torch.testing.assert_close(linear.float(), expected_linear, atol=0.1, rtol=0.02)
    torch.testing.assert_close(convolved.float(), expected_conv, atol=0.1, rtol=0.02)


def test_a_failing_fused_op_falls_back_to_the_plain_layers_once_with_one_warning(monkeypatch, caplog):
    from scrpriors.nets import fused_relu

    calls = []

    def broken(*args):
        calls.append(args)
        raise RuntimeError("unknown schema")

    for name in ("_LINEAR", "_CONV"):
        op = fused_relu._FusedOp(getattr(fused_relu, name).name)
        op.op = broken
        monkeypatch.setattr(fused_relu, name, op)
    monkeypatch.setattr(fused_relu, "cpu_has_native_bf16", lambda: True)
    x_nc, weight_oc, bias_o, conv, x_bchw = _layers()
    weight_oc, conv = weight_oc.bfloat16(), conv.bfloat16()
    with torch.no_grad():
        expected_linear = torch.relu(nn.functional.linear(x_nc.bfloat16(), weight_oc, bias_o.bfloat16()))
        expected_conv = torch.relu(conv(x_bchw.bfloat16()))
        for _ in range(3):
            assert torch.equal(fused_relu.linear_relu(x_nc, weight_oc, bias_o), expected_linear)
            assert torch.equal(fused_relu.conv_relu(conv, x_bchw), expected_conv)
    assert len(calls) == 2, "each op is tried once, then given up"
    warnings = [record.getMessage() for record in caplog.records if record.levelname == "WARNING"]
    assert len(warnings) == 2 and "_linear_pointwise failed" in warnings[0] and "unknown schema" in warnings[0]
    assert "_convolution_pointwise failed" in warnings[1]
