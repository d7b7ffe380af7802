"""Several processes building the same cache folder at once (two workers on one mesh): none fails, and a
reader never sees the folder half-written, missing once it appeared, or replaced."""

from __future__ import annotations

import json
import multiprocessing as mp
import os

from pipeline.io.atomic import atomic_dir

N_FILES = 12


def _writer(final, barrier, q):
    try:
        with atomic_dir(final) as tmp:
            for i in range(N_FILES):
                (tmp / f"part{i}.bin").write_bytes(os.urandom(4096))
            (tmp / "done.json").write_text(json.dumps({"pid": os.getpid()}))
            barrier.wait(timeout=20)  # every writer renames at the same moment
        q.put(("ok", ""))
    except BaseException as e:  # noqa: BLE001 - reported to the test
        q.put(("error", repr(e)))


def _reader(final, stop, q):
    seen, problems, owner = 0, [], None
    while not stop.is_set():
        if not final.is_dir():
            if seen:
                problems.append("the folder disappeared after it was complete")
            continue
        try:
            names = {p.name for p in final.iterdir()}
            pid = json.loads((final / "done.json").read_text())["pid"]
        except (OSError, ValueError) as e:
            problems.append(f"unreadable: {e!r}")
            continue
        seen += 1
        if len(names) != N_FILES + 1:
            problems.append(f"{len(names)} files")
        if owner is not None and pid != owner:
            problems.append("the folder was replaced by another writer's copy")
        owner = pid
    q.put(("reader", seen, problems[:5]))


def test_concurrent_writers_of_one_stage_folder(tmp_path):
    ctx = mp.get_context("fork")
    for trial in range(4):
        final = tmp_path / f"mesh{trial}" / "stage1-abc"
        n = 4
        barrier, q, stop = ctx.Barrier(n), ctx.Queue(), ctx.Event()
        reader = ctx.Process(target=_reader, args=(final, stop, q))
        reader.start()
        writers = [ctx.Process(target=_writer, args=(final, barrier, q)) for _ in range(n)]
        for w in writers:
            w.start()
        for w in writers:
            w.join(30)
        stop.set()
        reader.join(30)
        results = [q.get(timeout=10) for _ in range(n + 1)]
        errors = [r for r in results if r[0] == "error"]
        assert not errors, errors
        (_, seen, problems), = [r for r in results if r[0] == "reader"]
        assert seen > 0 and not problems, problems
        leftovers = [p.name for p in final.parent.iterdir() if p.name != final.name]
        assert not leftovers, leftovers  # the losers removed their temporary folders
