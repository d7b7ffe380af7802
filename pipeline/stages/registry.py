"""The one registry of stages: what each stage reads, which config keys it depends on, its code version.

A :class:`Stage` states its name, its input stages, the config keys it *claims* (dotted names; ``"stage2.*"``
claims a whole section), the external values it depends on (the mesh's content hash, the keypoint file's
hash, the encoder actually used), its code version and its run function. Everything else is derived here:

* the cache key of a stage = hash of (name, version, claimed values, externals, keys of its inputs), so a
  changed key reruns exactly the stages that claim it and everything downstream;
* the luigi tasks (``tasks/``) take their ``requires()`` from :meth:`Stage.input_names`;
* every stage folder records what its key was made from (``stage_info.json``).

Every key of the config schema is claimed by at least one stage or listed in :data:`NOT_RESULT_KEYS` with the
reason it does not change results; a test walks the schema so a stale cache cannot happen silently.
"""

from __future__ import annotations

import fnmatch
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..config.schema import Config, all_keys
from ..errors import collect_warnings
from ..io.atomic import atomic_write_json
from ..io.hashing import hash_json

__all__ = ["Stage", "StageContext", "NOT_RESULT_KEYS", "EXTERNALS", "expand_claims", "stage_params",
           "stage_keys", "run_stage", "STAGE_INFO", "Timings"]

#: config keys that do not change any stage's result, with the reason
NOT_RESULT_KEYS: dict[str, str] = {
    "preset": "a label naming where the config came from; the values themselves are keyed",
    "run.threads": "torch threads change speed, not results",
    "run.encoder": "keyed as the encoder actually used (externals encoder_stage1 / encoder_stage2), "
                   "so 'auto' after weights were added recomputes",
    "run.device": "keyed as the device actually used (external device), so 'auto' on a GPU machine recomputes",
    "render.device": "Cycles renders the same image on the GPU and the CPU (same samples and seed); speed only",
}

#: values from outside the config a stage may depend on
EXTERNALS = ("mesh", "keypoints", "encoder_stage1", "encoder_stage2", "device", "encoder_keypoints")

STAGE_INFO = "stage_info.json"

Log = Callable[[str], None]


class Timings(dict):
    """Seconds of a stage's sub-steps, ``{name: seconds}`` in the order they ran (``stage_info.json`` keeps
    them under ``summary.timings``; ``benchmarks/stage_times.py`` prints them)::

        t = Timings()
        with t("pool"):
            ...
    """

    @contextmanager
    def __call__(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self[name] = round(self.get(name, 0.0) + time.perf_counter() - t0, 3)


@dataclass
class StageContext:
    """What a stage's run function gets.

    Attributes:
        cfg: the resolved config.
        out: the (temporary) folder to write; renamed to the stage folder when the run returns.
        inputs: folder of every input stage, by stage name.
        mesh: path of the user's mesh file.
        keypoints: path of the user's keypoint file or "".
        externals: values of :data:`EXTERNALS` for this run.
        key: this stage's cache key (checkpoint signature).
        checkpoint: file for resumable state (checkpointed stages) or None.
        threads: torch threads for this stage.
        cores: cores this worker may use (Blender renders).
        log: a status line (luigi's status message).
        progress: ``progress(done, total, parts)`` for progress bars / status.
    """

    cfg: Config
    out: Path
    inputs: dict[str, Path]
    mesh: str = ""
    keypoints: str = ""
    externals: dict[str, str] = field(default_factory=dict)
    key: str = ""
    checkpoint: Path | None = None
    threads: int = 1
    cores: int = 1
    log: Log = lambda msg: None
    progress: Callable[[int, int, dict], None] | None = None


@dataclass(frozen=True)
class Stage:
    """One cached stage of the pipeline.

    Attributes:
        name: folder prefix and registry key (``render_train``).
        task: name of the luigi task derived from it (``RenderTrain``).
        title: a few words for progress lines.
        inputs: names of the input stages, or a function of the config returning them.
        claims: config keys the result depends on (``"section.*"`` for a whole section).
        externals: names from :data:`EXTERNALS` the result depends on.
        version: code version; bump it when the stage's code changes its results.
        run: ``run(ctx) -> dict`` writing the stage's files into ``ctx.out``; the dict goes into stage_info.
        checkpointed: the stage resumes from a checkpoint file beside its folder.
        params: ``params(cfg) -> {dotted key: value}``, values the stage sees in place of the config's (in its key
            beside the claims): the geometric stages see the optimised count, not the budget
            (:func:`pipeline.config.budget.budget_params`).
        params_read: the config keys ``params`` reads (for the walk of the schema: they change the key through its
            values).
    """

    name: str
    task: str
    title: str
    inputs: tuple[str, ...] | Callable[[Config], tuple[str, ...]]
    claims: tuple[str, ...]
    externals: tuple[str, ...]
    version: int
    run: Callable[[StageContext], dict]
    checkpointed: bool = False
    params: Callable[[Config], dict[str, Any]] | None = None
    params_read: tuple[str, ...] = ()

    def input_names(self, cfg: Config) -> tuple[str, ...]:
        return tuple(self.inputs(cfg)) if callable(self.inputs) else tuple(self.inputs)


def expand_claims(claims: tuple[str, ...]) -> list[str]:
    """The schema keys matched by ``claims`` (``"stage2.*"`` -> every key of section stage2), sorted; a claim
    ``"!pattern"`` removes the keys it matches (``"!stage2.polish_*"``: the polish stage claims those).

    Raises:
        ValueError: a claim matches no key of the schema (a typo would otherwise key nothing).
    """
    keys = list(all_keys())
    out: set[str] = set()
    drop: set[str] = set()
    for c in claims:
        pattern = c[1:] if c.startswith("!") else c
        hit = [k for k in keys if fnmatch.fnmatchcase(k, pattern)]
        if not hit:
            raise ValueError(f"stage claim '{c}' matches no config key")
        (drop if c.startswith("!") else out).update(hit)
    return sorted(out - drop)


def stage_params(stage: Stage, cfg: Config) -> dict[str, Any]:
    """The claimed config values of ``stage`` and its :attr:`Stage.params`: {dotted key: value}."""
    out = {k: cfg.get(k) for k in expand_claims(stage.claims)}
    if stage.params is not None:
        out.update(stage.params(cfg))
    return out


def stage_keys(stages: dict[str, Stage], cfg: Config, externals: dict[str, str],
               names: tuple[str, ...] | None = None) -> dict[str, str]:
    """Cache key of every stage in ``names`` (default: all) and of everything upstream of them."""
    keys: dict[str, str] = {}

    def key(name: str, path: tuple[str, ...] = ()) -> str:
        if name in keys:
            return keys[name]
        if name in path:
            raise ValueError(f"stage cycle: {' -> '.join(path + (name,))}")
        st = stages[name]
        ins = {i: key(i, path + (name,)) for i in st.input_names(cfg)}
        keys[name] = hash_json({"stage": name, "v": st.version, "params": stage_params(st, cfg),
                                "externals": {e: externals.get(e, "") for e in st.externals}, "inputs": ins})
        return keys[name]

    for n in names or tuple(stages):
        key(n)
    return keys


def _peak_memory() -> dict[str, float]:
    """The peak resident memory (MB) of this process and of the largest child process it waited for (Blender):
    under luigi, one process per stage, so these are the stage's."""
    import resource

    mb = lambda who: round(resource.getrusage(who).ru_maxrss / 1024, 1)  # noqa: E731  (KiB on Linux)
    return {"peak_rss_mb": mb(resource.RUSAGE_SELF), "peak_child_rss_mb": mb(resource.RUSAGE_CHILDREN)}


def run_stage(stage: Stage, ctx: StageContext, input_keys: dict[str, str]) -> dict:
    """Run ``stage`` into ``ctx.out`` and write ``stage_info.json`` (what the key was made from, the
    warnings raised, the wall time and the run function's summary)."""
    t0, started = time.perf_counter(), time.time()
    with collect_warnings() as warnings:
        summary = stage.run(ctx) or {}
    info = {"stage": stage.name, "key": ctx.key, "version": stage.version, "started": round(started, 3),
            "params": stage_params(stage, ctx.cfg),
            "externals": {e: ctx.externals.get(e, "") for e in stage.externals},
            "inputs": input_keys, "warnings": warnings.messages,
            "seconds": round(time.perf_counter() - t0, 3), **_peak_memory(), "summary": summary}
    atomic_write_json(ctx.out / STAGE_INFO, info)
    return info
