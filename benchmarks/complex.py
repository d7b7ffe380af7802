"""Complex shapes and scans: the acceptance numbers of the CAD meshes and the scan of ``../shared/meshes``, before
and after, from finished result folders.

    python -m benchmarks.complex --row "shapenet_car|after|/work/runs/c/car|/work/runs/c-car.log" ... \
        [--table benchmarks/results/complex-cpu] [--note "..."]

    # each result made by (the time log is /usr/bin/time -v's: wall time and the largest process's peak memory)
    /usr/bin/time -v .venv/bin/luigi --module tasks Abstract --mesh ../shared/meshes/<mesh>/<file> --preset cpu \
        --out <result> [--up=-z] > <log> 2>&1

A row is ``mesh|label|result folder|time log`` (the log may be left out; ``cpu_s`` is its user + system seconds:
the work of a run, which the load of other runs on the same cores changes less than its wall time). ``--gallery NAME=BEFORE,AFTER`` writes
``docs/gallery/complex-NAME.png``: four turntable frames (curves beside the surface render, parts behind the surface
grey) of the result before over the same frames after. The table has, per row, the wall seconds
and peak GB of the run, the seconds of the training renders, crossings, visible line precision / recall, loop rate,
line F, the curves, the texture strokes, the floaters removed and whether the training targets kept the hidden
lines (``render_train``'s clutter probe, where the run recorded it).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COLUMNS = ["wall_s", "cpu_s", "peak_gb", "render_train_s", "crossings", "line_precision_visible", "line_recall_visible",
           "loop_rate", "line_f", "turning", "n_curves", "n_texture_curves", "floaters_removed", "targets"]


def time_log(path: Path) -> dict:
    """Wall seconds and peak resident GB from a ``/usr/bin/time -v`` log (empty where there is none)."""
    if not path or not path.is_file():
        return {}
    text = path.read_text(errors="replace")
    out = {}
    m = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", text)
    if m:
        parts = [float(x) for x in m.group(1).split(":")]
        out["wall_s"] = round(sum(p * 60 ** i for i, p in enumerate(reversed(parts))), 1)
    cpu = [float(x) for x in re.findall(r"(?:User|System) time \(seconds\): ([\d.]+)", text)]
    if cpu:
        out["cpu_s"] = round(sum(cpu), 1)
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    if m:
        out["peak_gb"] = round(int(m.group(1)) / 1e6, 2)
    return out


def row(spec: str) -> dict:
    mesh, label, result, *log = spec.split("|")
    m = json.loads((Path(result) / "metrics.json").read_text())
    r = {"mesh": mesh, "label": label, "result": result}
    r.update({k: m.get(k) for k in COLUMNS if k in m})
    r["render_train_s"] = (m.get("seconds") or {}).get("render_train")
    r["floaters_removed"] = ((m.get("mesh") or {}).get("floaters") or {}).get("removed")
    layers = [w for w in m.get("warnings") or [] if "surface layers" in w]
    r["targets"] = (f"visible lines ({re.search(r'through ([0-9.]+) surface', layers[0]).group(1)} layers)"
                    if layers else "hidden lines")
    r.update(time_log(Path(log[0])) if log and log[0] else {})
    r["warnings"] = m.get("warnings")
    return r


def fmt(v) -> str:
    if v is None:
        return ""
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def write(rows: list[dict], table: Path, note: str) -> None:
    table.parent.mkdir(parents=True, exist_ok=True)
    table.with_suffix(".json").write_text(json.dumps({"rows": rows, "note": note}, indent=1))
    lines = ["# Complex shapes and scans (preset cpu, weight-free line loss)", "",
             "Made by `python -m benchmarks.complex` from the result folders below (definitions: "
             "`../shared/notes/metrics.md`; wall time and peak memory: `/usr/bin/time -v` of the run).", "",
             note, "", "| mesh | run | " + " | ".join(c.replace("line_", "") for c in COLUMNS) + " |",
             "|---|---|" + "---|" * len(COLUMNS)]
    lines += [f"| {r['mesh']} | {r['label']} | " + " | ".join(fmt(r.get(c)) for c in COLUMNS) + " |" for r in rows]
    lines += ["", "Result folders:", ""] + [f"- {r['mesh']} {r['label']}: `{r['result']}`" for r in rows] + [""]
    table.with_suffix(".md").write_text("\n".join(lines))


def gallery(before: Path, after: Path, png: Path, n: int = 4) -> Path:
    """``n`` turntable frames of ``before`` (top) and ``after`` (bottom), each frame the curves beside the surface."""
    from PIL import Image, ImageDraw

    rows = []
    for res in (before, after):
        gif = Image.open(res / "turntable.gif")
        frames = []
        for i in [round(k * gif.n_frames / n) for k in range(n)]:
            gif.seek(i)
            frames.append(gif.convert("RGB").copy())
        rows.append(frames)
    w, h = rows[0][0].size
    sheet = Image.new("RGB", (2 * w, 2 * (n // 2) * h), "white")
    for r, frames in enumerate(rows):
        for k, f in enumerate(frames):
            sheet.paste(f, ((k % 2) * w, (r * (n // 2) + k // 2) * h))
        ImageDraw.Draw(sheet).text((w - 60, r * (n // 2) * h + 4), "before" if r == 0 else "after", fill=(200, 0, 0))
    png.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(png)
    return png


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--row", action="append", default=[], help="mesh|label|result folder|time log")
    ap.add_argument("--table", default="benchmarks/results/complex-cpu")
    ap.add_argument("--note", default="")
    ap.add_argument("--gallery", action="append", default=[], help="NAME=BEFORE,AFTER result folders")
    a = ap.parse_args(argv)
    for g in a.gallery:
        name, pair = g.split("=", 1)
        b, f = pair.split(",")
        print(gallery(Path(b), Path(f), REPO / "docs" / "gallery" / f"complex-{name}.png"))
    rows = [row(s) for s in a.row]
    if rows:
        write(rows, REPO / a.table, a.note)
        print((REPO / a.table).with_suffix(".md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
