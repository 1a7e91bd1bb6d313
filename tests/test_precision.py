"""Mixed precision of the gradient steps (gnnpolicy/training/precision.py): the switch, and bf16
steps that train with float32 parameters and report float32 losses."""

import math

import pytest
import torch
from tensordict import TensorDict

from gnnpolicy.training import import_recipe, precision
from gnnpolicy.training.gradient_step import GradientStep
from gnnpolicy.training.precision import autocast_dtype, native_bf16
from test_recipe import RECIPE, tiny
from test_td3_recipe import RECIPE as TD3_RECIPE, tiny as td3_tiny


@pytest.mark.parametrize("capability, flags, native", [
    ("AVX512", {"avx512f", "avx512_bf16"}, True),
    ("AVX512", {"avx512f", "amx_bf16", "amx_tile"}, True),
    ("AVX512", {"avx512f"}, False),
    ("AVX2", {"avx2", "avx512_bf16"}, False),  # torch does not use the AVX-512 kernels there
])
def test_auto_is_bf16_exactly_where_the_cpu_computes_it_natively(monkeypatch, capability, flags, native):
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    monkeypatch.setattr(precision, "_cpu_flags", lambda: flags)
    assert native_bf16("cpu") is native
    assert autocast_dtype("auto", "cpu") == (torch.bfloat16 if native else None)
    assert autocast_dtype("fp32", "cpu") is None and autocast_dtype("bf16", "cpu") is torch.bfloat16
    with pytest.raises(ValueError, match="optim.precision='fp16'; allowed: auto, fp32, bf16"):
        autocast_dtype("fp16", "cpu")


class Regression(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.net = torch.nn.Linear(8, 1)
        self.seen = None

    def forward(self, td):
        prediction = self.net(td["x"])
        self.seen = prediction.dtype
        return TensorDict({"loss": (prediction.float() - td["y"]).pow(2).mean()})


def test_a_bf16_step_computes_in_bf16_and_keeps_float32_parameters_and_losses():
    torch.manual_seed(0)
    batch = TensorDict({"x": torch.randn(64, 8), "y": torch.randn(64, 1)}, [64])
    for dtype, seen in ((None, torch.float32), (torch.bfloat16, torch.bfloat16)):
        loss = Regression()
        before = loss.net.weight.detach().clone()
        step = GradientStep(loss, torch.optim.Adam(loss.parameters(), lr=1e-2), ["loss"], autocast_dtype=dtype)
        out = step(batch)
        assert loss.seen is seen and out["loss"].dtype is torch.float32 and math.isfinite(out["loss"].item())
        assert loss.net.weight.dtype is torch.float32 and not torch.equal(loss.net.weight, before)


def test_the_recipes_build_their_steps_with_the_precision_asked_for():
    ppo, td3 = import_recipe(RECIPE), import_recipe(TD3_RECIPE)
    for value, dtype in (("bf16", torch.bfloat16), ("fp32", None)):
        parts = ppo.build(ppo.config([f"optim.precision={value}", "env.num_envs=2", "optim.compile=false"]),
                          torch.device("cpu"))
        assert parts.update.autocast_dtype is dtype
        parts.env.close(), parts.eval_env.close()
        parts = td3.build(td3.config([f"optim.precision={value}", "env.num_envs=2", "optim.compile=false",
                                      "buffer.size=20000"]), torch.device("cpu"))
        assert parts.stepper.autocast_dtype is dtype
        parts.env.close(), parts.eval_env.close()


def test_the_recipes_train_in_bf16_and_refuse_an_unknown_precision(tmp_path):
    ppo = import_recipe(RECIPE).main(tiny(tmp_path / "ppo", 256, "optim.precision=bf16", "model=ggnn"))
    assert math.isfinite(ppo["eval_return_mean"]) and all(math.isfinite(v) for v in ppo["first_losses"])
    td3 = import_recipe(TD3_RECIPE).main(td3_tiny(tmp_path / "td3", 512, "optim.precision=bf16", "model=ggnn"))
    assert math.isfinite(td3["eval_return_mean"])
    assert ppo["precision"] == td3["precision"] == "bf16"  # what ran, as auto would resolve it too
    for recipe in (RECIPE, TD3_RECIPE):
        with pytest.raises(ValueError, match="optim.precision='half'; allowed: auto, fp32, bf16"):
            import_recipe(recipe).start(["optim.precision=half", f"logger.dir={tmp_path / 'no'}"])
    assert not (tmp_path / "no").exists()


def test_the_image_encoders_step_computes_in_bf16_and_keeps_float32_weights():
    from gnnpolicy.nn import ImageEncoder, TargetHead
    from gnnpolicy.training.reach_encoder import EncoderStep

    torch.manual_seed(0)
    images, targets = torch.rand(8, 1, 32, 32), torch.rand(8, 2) * 2 - 1
    for dtype, seen in ((None, torch.float32), (torch.bfloat16, torch.bfloat16)):
        encoder, head = ImageEncoder(image_size=32), TargetHead()
        dtypes = []
        head.register_forward_hook(lambda module, inputs, output: dtypes.append(output.dtype))
        before = next(encoder.parameters()).detach().clone()
        loss = EncoderStep(encoder, head, autocast_dtype=dtype)(images, targets)
        assert dtypes == [seen] and math.isfinite(loss)
        weight = next(encoder.parameters())
        assert weight.dtype is torch.float32 and not torch.equal(weight, before)


def test_the_reaching_recipe_takes_the_switch_for_its_update_and_its_encoder(gl, tmp_path):
    from test_reach_recipe import recipe as reach, tiny as reach_tiny

    for value, dtype in (("bf16", torch.bfloat16), ("fp32", None)):
        parts = reach().build(reach().config(reach_tiny(tmp_path, 128, f"optim.precision={value}")), torch.device("cpu"))
        assert parts.update.autocast_dtype is dtype and parts.encoder_step.autocast_dtype is dtype
        parts.env.close(), parts.eval_env.close()
    summary = reach().main(reach_tiny(tmp_path / "bf16", 64, "optim.precision=bf16"))
    assert math.isfinite(summary["eval_return_mean"]) and math.isfinite(summary["held_out"]["encoder_mse"])
    assert summary["precision"] == "bf16"
    with pytest.raises(ValueError, match="optim.precision='half'; allowed: auto, fp32, bf16"):
        reach().start(reach_tiny(tmp_path / "no", 64, "optim.precision=half"))
    assert not (tmp_path / "no").exists()
