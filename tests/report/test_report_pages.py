"""report.html and index.html: every section, images embedded, stage folders found from the cache."""

from __future__ import annotations

import re

from fake_result import METRICS, make_result

from pipeline.report import report_folder, write_index, write_report
from pipeline.report.folders import stage_folders
from pipeline.report.summary import result_row, write_summary


def _srcs(html: str) -> list[str]:
    return re.findall(r'<img src="([^"]*)"', html)


def test_stage_folders_walk_the_inputs(tmp_path):
    out, cache = make_result(tmp_path)
    found = stage_folders(out, cache)
    assert set(found) == {"eval", "render_novel", "stage2", "render_train"}
    assert found["render_novel"].name == "render_novel-nov1"
    assert stage_folders(tmp_path / "elsewhere", cache) == {}


def test_report_has_every_section_and_embeds_every_image(tmp_path, monkeypatch):
    out, cache = make_result(tmp_path)
    kp = tmp_path / "kp.json"
    kp.write_text("[[0, 0, 0], [0.3, 0.2, 0.1]]")
    monkeypatch.setenv("WIR3D_CACHE", str(cache))
    page = write_report(out, keypoints=kp).read_text()
    for anchor in ("views", "stages", "turntable", "keypoints", "metrics", "definitions", "warnings", "encoder",
                   "seconds", "config"):
        assert f"id={anchor}>" in page, anchor
    srcs = _srcs(page)
    # 6 novel views x (surface, target, curves) + 3 x (stage I, I+II) + turntable + contact sheet + 3 keypoint views
    assert len(srcs) == 18 + 6 + 2 + 3
    assert all(s.startswith("data:image/") for s in srcs)
    assert "http://" not in page.replace("http://www.w3.org", "") and "https://" not in page
    assert 'href="#def-coverage"' in page and 'id="def-coverage"' in page
    assert "mesh had 3 duplicate faces; removed" in page and "no weights here" in page
    assert "[stage1]" in page and "iterations" in page  # the resolved config
    assert "2 stage I + 2 stage II" in page and "device" in page
    assert "data-images=\"pending\"" in page  # the page's own image check sets ok / failed when loaded


def test_report_without_the_cache_says_so(tmp_path, monkeypatch):
    out, _ = make_result(tmp_path)
    monkeypatch.setenv("WIR3D_CACHE", str(tmp_path / "no-cache"))
    page = write_report(out).read_text()
    assert "were not found" in page and len(_srcs(page)) == 2  # turntable and contact sheet


def test_index_links_reports_and_embeds_thumbnails(tmp_path, monkeypatch):
    monkeypatch.setenv("WIR3D_CACHE", str(tmp_path / "cache"))
    a, _ = make_result(tmp_path, "a")
    b, _ = make_result(tmp_path, "b", {**METRICS, "coverage": 0.03})
    rows = [result_row("a", "/d/a.obj", a, "ok"), result_row("b", "/d/b.obj", b, "ok"),
            result_row("bad", "/d/bad.obj", tmp_path / "bad", "rejected", "mesh has no faces")]
    write_summary(tmp_path, rows, {"dataset": "d", "preset": "smoke"})
    pages = report_folder(tmp_path)  # every ok mesh's report, then the index
    assert [p.name for p in pages] == ["report.html", "report.html", "index.html"]
    html = write_index(tmp_path).read_text()
    assert 'href="a/report.html"' in html and 'href="b/report.html"' in html and "bad/report.html" not in html
    assert "mesh has no faces" in html and "1 rejected" in html
    assert len(_srcs(html)) == 3 and all(s.startswith("data:image/png") for s in _srcs(html))
    assert "0.025" in html  # the mean coverage of the two ok meshes


def test_report_draws_the_texture_strokes_purple(tmp_path, monkeypatch):
    """curves.json's ``texture`` flags: those curves are drawn in their own colour in the view grid."""
    import base64
    import io
    import json

    import numpy as np
    from PIL import Image

    out, cache = make_result(tmp_path, textured=True)
    monkeypatch.setenv("WIR3D_CACHE", str(cache))

    def curves_images(page: str) -> list[np.ndarray]:
        srcs = re.findall(r'<img src="data:image/png;base64,([^"]*)" alt="curves \d+"', page)
        return [np.asarray(Image.open(io.BytesIO(base64.b64decode(s))).convert("RGB"), float) / 255 for s in srcs]

    def purple(imgs) -> float:  # blue above red and green: purple ink (black and red inks on white never are)
        return float(np.mean([((im[..., 2] - im[..., 0] > 0.04) & (im[..., 2] - im[..., 1] > 0.1)).mean() for im in imgs]))

    def red(imgs) -> float:
        return float(np.mean([((im[..., 0] - im[..., 2] > 0.3)).mean() for im in imgs]))

    plain = write_report(out).read_text()
    doc = json.loads((out / "curves.json").read_text())
    for i, c in enumerate(doc["curves"]):
        c["texture"] = i == 3
    (out / "curves.json").write_text(json.dumps(doc))
    marked = write_report(out).read_text()
    assert "texture strokes purple" in marked and "texture strokes purple" not in plain
    a, b = curves_images(plain), curves_images(marked)
    assert len(a) == len(b) == 6
    assert purple(a) == 0 and purple(b) > 0 and red(b) < red(a)
