"""The stage registry: cache keys derived from claimed config keys, and every config key claimed."""

from __future__ import annotations

import pytest

from pipeline.config import load_config
from pipeline.config.schema import all_keys
from pipeline.stages import FINAL, STAGES, keys_for
from pipeline.stages.registry import EXTERNALS, NOT_RESULT_KEYS, expand_claims

EXT = {"mesh": "m" * 16, "keypoints": "", "encoder_stage1": "lines", "encoder_stage2": "lines"}


def _downstream(name: str, cfg) -> set[str]:
    """Stages that depend on ``name`` (directly or not), computed from the inputs alone."""
    out: set[str] = set()
    changed = True
    while changed:
        changed = False
        for s in STAGES.values():
            if s.name not in out and (name in s.input_names(cfg) or out & set(s.input_names(cfg))):
                out.add(s.name)
                changed = True
    return out


def _changed(over: dict, ext: dict | None = None) -> set[str]:
    cfg = load_config("cpu")
    a = keys_for(cfg, EXT)
    b = keys_for(load_config("cpu", over), ext or EXT)
    assert set(a) == set(b)
    return {n for n in a if a[n] != b[n]}


def test_every_config_key_is_claimed_or_declared_result_free():
    claimed = set()
    for st in STAGES.values():
        claimed |= set(expand_claims(st.claims)) | set(st.params_read)
    unclaimed = set(all_keys()) - claimed - set(NOT_RESULT_KEYS)
    assert not unclaimed, f"config keys no stage claims (a stale cache would follow): {sorted(unclaimed)}"
    assert not (claimed & set(NOT_RESULT_KEYS)), "a key cannot both change results and not"
    for st in STAGES.values():
        assert set(st.externals) <= set(EXTERNALS)


def test_a_claim_matching_nothing_is_an_error():
    with pytest.raises(ValueError, match="matches no config key"):
        expand_claims(("stage3.*",))


def test_final_stage_needs_every_stage_the_run_uses():
    cfg = load_config("cpu")
    # the exact distance on a CPU: no neural SDF is fitted
    assert set(keys_for(cfg, EXT)) == set(STAGES) - {"sdf"}
    neural = load_config("cpu", {"sdf.backend": "neural"})
    assert set(keys_for(neural, EXT)) == set(STAGES)
    furthest = load_config("cpu", {"stage1.init": "furthest", "stage2.init": "furthest"})
    assert set(keys_for(furthest, EXT)) == set(STAGES) - {"sdf"}  # the final choice still reads the evidence
    assert FINAL in STAGES


def test_the_final_choice_and_the_polish_are_in_the_graph_only_where_they_work():
    from pipeline.stages.polish import geometric_curves_stage as final_curves_stage

    cfg = load_config("cpu")
    assert final_curves_stage(cfg) == "polish" and STAGES["polish"].input_names(cfg)[-1] == "select"
    no_polish = load_config("cpu", {"stage2.polish_steps": 0})
    assert final_curves_stage(no_polish) == "select" and "polish" not in keys_for(no_polish, EXT)
    assert "select" in STAGES["strokes"].input_names(no_polish)
    neither = load_config("cpu", {"stage2.polish_steps": 0, "stage2.select_swaps": 0})
    assert final_curves_stage(neither) == "stage2"
    assert not {"select", "polish"} & set(keys_for(neither, EXT))
    only_polish = load_config("cpu", {"stage2.select_swaps": 0})
    assert STAGES["polish"].input_names(only_polish)[-1] == "stage2"


def test_a_polish_key_reruns_the_polish_the_final_strokes_and_the_evaluation_only():
    assert _changed({"stage2.polish_lr": 0.002}) == {"polish", "strokes", "eval"}
    assert _changed({"stage2.polish_steps": 40}) == {"polish", "strokes", "eval"}


def test_a_select_key_reruns_the_choice_the_polish_and_the_evaluation():
    assert _changed({"stage2.select_swaps": 20}) == {"select", "polish", "strokes", "eval"}
    assert _changed({"stage2.select_swap_lam": 5.0}) == {"select", "polish", "strokes", "eval"}


def test_a_negative_claim_removes_keys():
    assert "stage2.polish_lr" in expand_claims(("stage2.*",))
    kept = expand_claims(("stage2.*", "!stage2.polish_*"))
    assert "stage2.polish_lr" not in kept and "stage2.lr" in kept


@pytest.mark.parametrize("key,value", [("stage2.lr", 0.01), ("stage2.outline_share", 0.5), ("stage2.w_chamfer", 3.0)])
def test_a_stage2_key_changes_stage2_and_downstream_only(key, value):
    cfg = load_config("cpu")
    assert _changed({key: value}) == {"stage2"} | _downstream("stage2", cfg)
    assert "stage1" not in _changed({key: value})


def test_the_budget_changes_every_curve_stage_not_the_renders():
    changed = _changed({"run.n_curves": 80})
    assert {"pool", "stage1", "stage2", "select", "polish", "strokes", "eval"} <= changed
    assert not {"clean", "render_train", "render_novel", "evidence"} & changed
    # below optimise_min (40 in cpu) a level is the final choice of the same optimised curves
    assert _changed({"run.n_curves": 20}) == {"strokes", "eval"}


def test_a_stage1_key_changes_stage1_stage2_and_eval():
    assert _changed({"stage1.lr": 0.01}) == {"stage1", "stage2", "select", "polish", "strokes", "eval"}


def test_canny_keys_rerun_only_the_stages_that_use_canny_targets():
    users = {s.name for s in STAGES.values() if any(c.startswith("render.canny") for c in s.claims)}
    assert "stage2" in users and not any(n.startswith("render_") for n in users)
    cfg = load_config("cpu")
    expected = set(users)
    for u in users:
        expected |= _downstream(u, cfg)
    present = set(keys_for(cfg, EXT))
    assert _changed({"render.canny_low": 0.05}) == expected & present


def test_render_keys_rerun_the_renders():
    changed = _changed({"render.hidden_lines": False})
    assert {"render_train", "render_novel", "render_turntable", "stage1", "stage2", "select", "polish", "strokes", "eval"} <= changed
    assert "clean" not in changed
    assert _changed({"views.res": 128}) >= {"render_train", "stage1", "stage2", "select", "polish", "strokes", "eval"}
    assert "render_novel" not in _changed({"views.res": 128})


def test_result_free_keys_change_no_key():
    assert _changed({"run.threads": 2}) == set()


def test_the_encoder_actually_used_is_keyed_not_the_requested_mode():
    # 'auto' that resolves to the line loss is the same computation as 'lines' ...
    assert _changed({"run.encoder": "lines"}) == set()
    # ... but once weights appear, 'auto' resolves to clip and the optimisation stages recompute.
    with_weights = dict(EXT, encoder_stage1="clip", encoder_stage2="clip")
    assert _changed({}, with_weights) == {"stage1", "stage2", "select", "polish", "strokes", "eval"}
    assert _changed({}, dict(EXT, encoder_stage2="clip")) == {"stage2", "select", "polish", "strokes", "eval"}


def test_mesh_and_keypoints_are_keyed():
    assert _changed({}, dict(EXT, mesh="n" * 16)) == set(keys_for(load_config("cpu"), EXT))
    assert _changed({}, dict(EXT, keypoints="abc")) == {"stage2", "select", "polish", "strokes", "eval"}


def test_planned_mode_follows_the_weights_on_disk(tmp_path, monkeypatch):
    from pipeline.models import weights
    from pipeline.models.clip import checkpoint_filename
    from pipeline.models.encoder import planned_mode

    monkeypatch.setattr(weights, "CLIP_DEFAULT_CACHE", str(tmp_path / "no-cache"))
    monkeypatch.delenv(weights.ENV_WEIGHTS, raising=False)
    assert planned_mode("auto", "RN101", weights_dir=str(tmp_path)) == "lines"
    (tmp_path / checkpoint_filename("RN101")).write_bytes(b"x")
    assert planned_mode("auto", "RN101", weights_dir=str(tmp_path)) == "clip"
    assert planned_mode("lines", "RN101", weights_dir=str(tmp_path)) == "lines"
    assert planned_mode("clip-random", "RN101") == "clip-random"
