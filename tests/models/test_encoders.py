"""CLIP encoders: layer shapes, checkpoint loading by name, encoder modes, offline errors, LPIPS."""

from __future__ import annotations

import os

import pytest
import torch

from pathlib import Path

from pipeline.models import encoder as encoder_module
from pipeline.models import weights as weights_module
from pipeline.models.clip import ClipEncoder, _random_clip, checkpoint_filename, find_checkpoint, random_clip_encoder, random_state_dict, require_clip_weights
from pipeline.models.encoder import resolve_encoder
from pipeline.models.lpips import build_lpips
from pipeline.models.weights import ENV_OFFLINE, ENV_WEIGHTS, weights_dir
from pipeline.errors import UserError


@pytest.fixture(autouse=True)
def hermetic_weights(tmp_path, monkeypatch):
    """No network, no $WIR3D_WEIGHTS, and empty default caches, whatever the machine has."""
    monkeypatch.setenv(ENV_OFFLINE, "1")
    monkeypatch.delenv(ENV_WEIGHTS, raising=False)
    monkeypatch.setattr(weights_module, "CLIP_DEFAULT_CACHE", str(tmp_path / "clip-cache"))
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))


@pytest.fixture(scope="module")
def ckpt_dir(tmp_path_factory):
    """A random RN101 checkpoint in the OpenAI format, saved under its official file name."""
    d = tmp_path_factory.mktemp("weights")
    torch.save(random_state_dict("RN101", seed=1), d / checkpoint_filename("RN101"))
    return d


@pytest.fixture(scope="module")
def rn101(ckpt_dir):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(ENV_OFFLINE, "1")
        choice = resolve_encoder("clip", "RN101", weights_dir=str(ckpt_dir))
    return choice


def _shapes(acts):
    return [tuple(a.shape[1:]) for a in acts]


def test_checkpoint_file_names():
    assert checkpoint_filename("RN101") == "RN101.pt"
    assert checkpoint_filename("RN50x16") == "RN50x16.pt"
    assert checkpoint_filename("ViT-B/32") == "ViT-B-32.pt"
    assert checkpoint_filename("ViT-L/14") == "ViT-L-14.pt"


def test_the_checkpoint_table_read_from_the_source_is_the_librarys():
    import clip

    from pipeline.models.clip import clip_models

    assert clip_models() == clip.clip._MODELS and "RN50x16" in clip_models()


@pytest.fixture(scope="module")
def torchscript_rn50(tmp_path_factory):
    """A random RN50 saved the way OpenAI ships CLIP: a TorchScript archive (``torch.jit.trace`` of the whole
    CLIP, conv / linear / attention weights in fp16) under the official file name; with a batch of
    images and their embedding computed directly with those weights."""
    import copy
    import warnings

    from pipeline.models.clip import _import_clip

    clip = _import_clip()
    model = _random_clip("RN50", 7)
    clip.model.convert_weights(model)                  # fp16, as OpenAI's files
    res = model.visual.input_resolution
    d = tmp_path_factory.mktemp("jit-weights")
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(model, (torch.zeros(1, 3, res, res), torch.zeros(1, 77, dtype=torch.long)),
                                 check_trace=False)
        traced.save(str(d / checkpoint_filename("RN50")))
        del traced
        visual = copy.deepcopy(model.visual).float().eval()
        x = (torch.rand(2, 3, res, res, generator=torch.Generator().manual_seed(0)) - 0.45) / 0.27
        emb = visual(x)                                # the direct computation with the file's weights
    return {"dir": d, "x": x, "emb": emb}


def test_torchscript_checkpoint_is_loaded_with_its_own_weights(torchscript_rn50):
    import warnings

    d, x, same = torchscript_rn50["dir"], torchscript_rn50["x"], torchscript_rn50["emb"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        archive = torch.jit.load(str(d / "RN50.pt"))   # really a TorchScript archive, not a state dict
    assert isinstance(archive, torch.jit.ScriptModule)
    sd = archive.state_dict()
    assert sd["visual.conv1.weight"].dtype == torch.float16
    del archive

    choice = resolve_encoder("clip", "RN50", weights_dir=str(d))
    enc = choice.encoder
    assert choice.mode == "clip" and choice.warning is None and not enc.is_random and enc.label == "RN50"
    # the network holds the file's weights (the attention pool is not touched by BN folding) ...
    for key in ("attnpool.c_proj.weight", "attnpool.q_proj.bias", "attnpool.positional_embedding"):
        assert torch.equal(enc.visual.get_parameter(key), sd[f"visual.{key}"].float()), key
    # ... and computes with them: the embedding is the direct one, not that of other weights
    with torch.no_grad():
        _, emb = enc(x)
        other = random_clip_encoder("RN50", seed=8)(x)[1]   # same architecture, other weights
    scale = float(same.abs().max())
    assert float((emb - same).abs().max()) <= 1e-3 * scale  # BN folding changes the rounding only
    assert float((emb - other).abs().max()) > 0.1 * scale
    assert float(torch.nn.functional.cosine_similarity(emb, other).max()) < 0.99


def test_rn101_loaded_by_name_from_weights_dir(rn101):
    assert rn101.mode == "clip" and rn101.warning is None
    enc = rn101.encoder
    assert not enc.is_random and enc.input_res == 224 and "random" not in enc.label
    x = torch.rand(2, 3, 224, 224)
    with torch.no_grad():
        acts, emb = enc(enc.normalize(x))
        ref = enc.visual(enc.normalize(x))               # clip's own forward
    assert _shapes(acts) == [(64, 56, 56), (256, 56, 56), (512, 28, 28), (1024, 14, 14), (2048, 7, 7)]
    assert emb.shape == (2, 512) and emb.dtype == torch.float32
    assert torch.allclose(emb, ref, rtol=1e-4, atol=1e-5)


def test_encoder_is_frozen_and_stays_in_eval(rn101):
    enc = rn101.encoder
    assert all(not p.requires_grad for p in enc.parameters())
    enc.train()
    assert not enc.training and not any(m.training for m in enc.modules())
    assert all(p.dtype == torch.float32 for p in enc.parameters())
    x = torch.rand(1, 3, 224, 224, requires_grad=True)
    acts, emb = enc(enc.normalize(x))
    (acts[2].mean() + emb.sum()).backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert all(p.grad is None for p in enc.parameters())


def test_rn50x16_layer_shapes_random():
    choice = resolve_encoder("clip-random", "RN50x16", seed=0)
    enc = choice.encoder
    assert choice.mode == "clip-random" and "random" in choice.warning and "random" in enc.label
    assert enc.input_res == 384 and enc.is_random
    with torch.no_grad():
        acts, emb = enc(enc.normalize(torch.rand(1, 3, 384, 384)))
    s = _shapes(acts)
    assert s[2] == (768, 48, 48) and s[3] == (1536, 24, 24)
    assert emb.shape == (1, 768)
    assert all(torch.isfinite(a).all() for a in acts)


def test_batchnorm_folding_keeps_the_function():
    import copy
    model = _random_clip("RN50", 3)
    plain = ClipEncoder(copy.deepcopy(model.visual), "RN50", random_init=True, fuse_bn=False)
    fused = ClipEncoder(model.visual, "RN50", random_init=True)
    assert fused.fused_bn and not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    x = plain.normalize(torch.rand(1, 3, 224, 224))
    with torch.no_grad():
        a, ea = plain(x)
        b, eb = fused(x)
    for p, q in zip(a + [ea], b + [eb]):
        assert float((p - q).abs().max()) <= 1e-3 * float(p.abs().max())


def test_vit_tokens_are_spatial_grids():
    enc = random_clip_encoder("ViT-B/32", seed=0)
    x = enc.normalize(torch.rand(2, 3, 224, 224))
    captured = {}
    h = enc.visual.transformer.resblocks[2].register_forward_hook(lambda m, i, o: captured.setdefault("o", o))
    with torch.no_grad():
        acts, emb = enc(x)
        ref = enc.visual(x)
    h.remove()
    assert len(acts) == 12 and enc.layer_names[2] == "resblock2"
    assert all(tuple(a.shape) == (2, 768, 7, 7) for a in acts)
    tok = captured["o"]                                   # (1 + 49, B, 768), LND
    i, j = 3, 5
    assert torch.allclose(acts[2][:, :, i, j], tok[1 + i * 7 + j], atol=1e-6)
    assert torch.allclose(emb, ref, rtol=1e-4, atol=1e-5)


def test_other_input_size_resamples_positional_embedding():
    enc = random_clip_encoder("RN50", res=160)
    with torch.no_grad():
        acts, emb = enc(enc.normalize(torch.rand(1, 3, 160, 160)))
    assert _shapes(acts)[2:4] == [(512, 20, 20), (1024, 10, 10)] and emb.shape == (1, 1024)
    assert "@160px" in enc.label
    with pytest.raises(UserError):
        random_clip_encoder("RN50", res=150)


def test_clip_without_weights_raises_one_line(tmp_path):
    with pytest.raises(UserError) as e:
        resolve_encoder("clip", "RN50x16", weights_dir=str(tmp_path / "empty"))
    msg = str(e.value)
    assert "\n" not in msg
    assert "RN50x16.pt" in msg and "https://" in msg and "WIR3D_WEIGHTS" in msg
    with pytest.raises(UserError) as e2:                  # the cheap up-front check says the same
        require_clip_weights("RN50x16", weights_dir=str(tmp_path / "empty"))
    assert str(e2.value) == msg


def test_auto_without_weights_falls_back_to_lines(tmp_path):
    choice = resolve_encoder("auto", "RN101", weights_dir=str(tmp_path / "empty"))
    assert choice.encoder is None and choice.mode == "lines"
    assert choice.warning and "RN101.pt" in choice.warning and "\n" not in choice.warning


def test_auto_with_weights_uses_clip(ckpt_dir, monkeypatch):
    calls = []
    monkeypatch.setattr(encoder_module, "load_clip_encoder", lambda name, **kw: calls.append((name, kw)) or "ENC")
    choice = resolve_encoder("auto", "RN101", weights_dir=str(ckpt_dir))
    assert choice.mode == "clip" and choice.encoder == "ENC" and choice.warning is None
    assert calls[0][0] == "RN101" and calls[0][1]["weights_dir"] == str(ckpt_dir)


def test_env_var_points_to_weights(ckpt_dir, monkeypatch):
    monkeypatch.setenv(ENV_WEIGHTS, str(ckpt_dir))
    assert weights_dir() == ckpt_dir
    assert find_checkpoint("RN101") == ckpt_dir / "RN101.pt"
    assert require_clip_weights("RN101") == ckpt_dir / "RN101.pt"
    assert weights_dir("/some/where") == Path("/some/where")   # explicit beats the env


def test_lines_mode_and_bad_names():
    c = resolve_encoder("lines", "RN101")
    assert c.encoder is None and c.mode == "lines" and c.warning is None
    with pytest.raises(UserError):
        resolve_encoder("clipp", "RN101")
    with pytest.raises(UserError):
        resolve_encoder("clip-random", "RN42")


def test_wrong_or_broken_checkpoint_is_a_user_error(ckpt_dir, tmp_path):
    d = tmp_path / "w"
    d.mkdir()
    os.symlink(ckpt_dir / "RN101.pt", d / "RN50.pt")      # an RN101 file under RN50's name
    with pytest.raises(UserError) as e:
        resolve_encoder("clip", "RN50", weights_dir=str(d))
    assert "RN50" in str(e.value) and "\n" not in str(e.value)
    (d / "RN50x4.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(UserError) as e:
        resolve_encoder("clip", "RN50x4", weights_dir=str(d))
    assert "RN50x4.pt" in str(e.value) and "\n" not in str(e.value)


def test_lpips_backbone_urls_are_torchvisions():
    from torchvision import models as tvm

    from pipeline.models.lpips import BACKBONE_URLS

    assert BACKBONE_URLS == {"vgg": tvm.VGG16_Weights.IMAGENET1K_V1.url, "alex": tvm.AlexNet_Weights.IMAGENET1K_V1.url}


def test_no_weights_no_heavy_import():
    """Without weights on disk the weight-free path is taken without importing clip, lpips or torchvision (seconds
    of every stage of every run)."""
    import subprocess
    import sys

    code = ("import sys; from pipeline.models.encoder import resolve_encoder; from pipeline.models.lpips import "
            "build_lpips; from pipeline.errors import UserError\n"
            "c = resolve_encoder('auto', 'RN101', weights_dir='/nonexistent', download=False)\n"
            "assert c.encoder is None\n"
            "try:\n    build_lpips('alex', weights_dir='/nonexistent', download=False)\nexcept UserError:\n    pass\n"
            "print(sorted(m for m in ('clip', 'lpips', 'torchvision') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={**__import__("os").environ,
                       "WIR3D_WEIGHTS": "/nonexistent", "WIR3D_OFFLINE": "1"})
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[]", r.stdout


def test_lpips_offline_errors_and_random_backbone(tmp_path):
    with pytest.raises(UserError) as e:
        build_lpips("vgg")
    assert "vgg16-397923af.pth" in str(e.value) and "\n" not in str(e.value)
    m = build_lpips("vgg-random")
    assert m.is_random and "random" in m.label and not m.training
    assert all(not p.requires_grad for p in m.parameters())


def test_lpips_loads_backbone_file(tmp_path):
    from torchvision import models as tvm
    ref = tvm.alexnet(weights=None)
    sd = {k: v.half() for k, v in ref.state_dict().items()}   # fp16 keeps the test file small
    torch.save(sd, tmp_path / "alexnet-owt-7be5be79.pth")
    m = build_lpips("alex", weights_dir=str(tmp_path))
    assert not m.is_random
    assert torch.equal(m.net.slice1[0].weight, sd["features.0.weight"].float())
    assert torch.equal(getattr(m.net.slice5, "10").bias, sd["features.10.bias"].float())
