"""The CLIP path through the command line: honest offline behaviour and the clip-random smoke run."""

from __future__ import annotations

import json

import pytest

from test_cli import run_cli


def _env_no_weights(tmp_path, monkeypatch):
    empty = tmp_path / "weights"
    empty.mkdir()
    monkeypatch.setenv("WIR3D_WEIGHTS", str(empty))
    return empty


def test_encoder_clip_without_weights_fails_with_one_line(tmp_path, spot_path, monkeypatch):
    _env_no_weights(tmp_path, monkeypatch)
    out = tmp_path / "out"
    r = run_cli(["--mesh", str(spot_path), "--preset", "smoke", "--encoder", "clip", "--out", str(out)],
                tmp_path / "cache", timeout=120)
    assert r.returncode != 0
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1, r.stderr
    assert "RN101.pt" in lines[0] and "Traceback" not in r.stderr
    assert not (out / "curves.json").exists()


@pytest.mark.slow
def test_encoder_auto_without_weights_falls_back_and_says_so(tmp_path, spot_path, monkeypatch):
    _env_no_weights(tmp_path, monkeypatch)
    out = tmp_path / "out"
    r = run_cli(["--mesh", str(spot_path), "--preset", "smoke", "--encoder", "auto", "--out", str(out),
                 "--set", "stage1.iterations=20 stage2.iterations=10"], tmp_path / "cache", timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["encoder"] == "lines" and m["encoder_requested"] == "auto"
    assert m["encoder_warnings"] and "RN101" in m["encoder_warnings"][0]


@pytest.mark.slow
def test_smoke_clip_runs_both_stages_through_clip_random(tmp_path, spot_path):
    out = tmp_path / "out"
    r = run_cli(["--mesh", str(spot_path), "--preset", "smoke-clip", "--out", str(out)], tmp_path / "cache",
                timeout=400)
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["encoder"] == "clip-random"
    assert m["encoder_stage1"] == "clip-random" and m["encoder_stage2"] == "clip-random"
    assert "random" in m["label"]
    doc = json.loads((out / "curves.json").read_text())
    assert {c["stage"] for c in doc["curves"]} == {1, 2}
