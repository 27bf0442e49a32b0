"""Named sweeps run cell by cell, locally or on Ray (``hev-gym sweep NAME --out DIR``).

A sweep is a named list of *cells*; a cell is a pure function of its parameters whose result
is JSON. The sweeps:

==============  ==============================================================================
``appendix-a``  the thesis' Appendix-A study (:mod:`hev_gym.experiments.appendix_a`): one cell
                per hybrid x thesis cycle (24 runs each, batched through the plant), one for
                the conventional van, one for the regenerative-braking evaluation;
                ``results.csv`` is ``reproduce appendix-a``'s ``appendix_a.csv``
``benchmark``   configuration x set x cycle x controller, each one run of the evaluation
                protocol (:func:`hev_gym.baselines.evaluate.evaluate`), the benchmark's rows
``train``       one :func:`hev_gym.agents.train.train` run per seed (the ``[train]`` extra)
==============  ==============================================================================

Files in ``DIR``:

=====================  =======================================================================
``sweep.json``         the manifest: name, parameters, the cells (id and parameters)
``cells/<id>.json``    one finished cell (id, parameters, result), written the moment it ends
``runs/<id>/``         a ``train`` cell's training run (agent, learning curve, ``run.json``)
``results.csv``        every row, in the manifest's cell order, written when all cells are done
``results.json``       name, parameters and the same rows
``run_log.json``       one entry per invocation: backend, host, start and end (UTC), wall time
                       of each cell computed, the cells skipped as already done
=====================  =======================================================================

Guarantees: every file is written to a temporary name and renamed, so a file present is
complete. A sweep started again in the same ``DIR`` skips the cells whose file it wrote there
(listed as written in ``cells/.hev-gym-outputs``) and reads back with the same parameters, and
computes only the rest; ``results.*`` appear only once every cell is done. A cell of a cycle
CSV file has the digest of the file's samples among its parameters (``cycle_sha256``), so a
file edited since its cells ran makes them stale: they are computed again, on the new trace.
So does another hev-gym: every cell has the digest of the code that computes it
(``code_sha256``), and an upgrade or an edited checkout computes the cells again.
A user's file where the sweep writes (``sweep.json``, ``run_log.json``, ``results.*``, a
cell's file) is refused before any cell runs; so is a cell file the sweep did not write
there, even one of the cell's id and parameters (copied from another ``DIR``, or written by
hand): it is neither reused nor overwritten.
``results.*`` and the cell files hold no time or host, and no path outside ``DIR`` but the
(absolute) paths of the cycle files given: the ``local`` and ``ray`` backends write them byte
for byte the same (tested).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import re
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hev_gym.atomic import (
    OutputError,
    atomic_write,
    check_outputs,
    created_by,
    output_dir,
    owned_in,
    remove_output,
    remove_owned_tree,
    temporary_name,
)
from hev_gym.errors import Interrupted, ParameterError
from hev_gym.experiments.processes import MAX_WORKERS, max_local_workers, run_unordered
from hev_gym.params import comma_list

__all__ = ["BACKENDS", "SWEEPS", "Cell", "Sweep", "SweepInterrupted", "SweepResult",
           "build_sweep", "run_cell", "run_sweep"]

FORMAT = "hev-gym-sweep/1"
BACKENDS = ("local", "ray")
SWEEPS = ("appendix-a", "benchmark", "train")
_SAFE = re.compile(r"[^A-Za-z0-9_.+-]")


class SweepInterrupted(Interrupted):
    """The sweep stopped by the user; the finished cells are kept (run it again to resume)."""


@dataclass(frozen=True)
class Cell:
    """One cell: a file-safe id and the JSON parameters its function is called with."""

    id: str
    params: dict[str, Any]


@dataclass(frozen=True)
class Sweep:
    """A named sweep: its parameters, its cells, and how their results combine."""

    name: str
    params: dict[str, Any]
    cells: tuple[Cell, ...]
    #: (cell, result) pairs in cell order -> the rows of results.json
    rows: Callable[[list[tuple[Cell, Any]]], list[dict[str, Any]]]
    #: the rows -> results.csv
    csv: Callable[[list[dict[str, Any]]], str]

    def manifest(self) -> dict[str, Any]:
        return {"format": FORMAT, "name": self.name, "parameters": self.params,
                "cells": [{"id": c.id, "params": c.params} for c in self.cells]}


@dataclass(frozen=True)
class SweepResult:
    """What :func:`run_sweep` did."""

    out: Path
    name: str
    cells: int
    computed: tuple[str, ...]
    skipped: tuple[str, ...]
    wall_time_s: float
    files: tuple[Path, ...] = field(default=())


# ------------------------------------------------------------------------------ files
def _dumps(obj: Any) -> str:
    """The one JSON form of every file of a sweep (sorted keys; NaN is an error)."""
    return json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n"


_atomic_write = atomic_write


def _cell_id(*parts: Any) -> str:
    return _SAFE.sub("_", "_".join(str(p) for p in parts))


def _kw(em_kw: float) -> str:
    return f"{em_kw:g}kW"


def _jsonable(value: Any) -> Any:
    """numpy scalars -> Python numbers, non-finite floats -> None, recursively."""
    import numpy as np

    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


#: the cell parameter holding the samples' digest (:meth:`hev_gym.cycles.Cycle.samples_sha256`)
#: of each cycle file the cell reads, by path: a cell names a file by its path, but its
#: result is that of the file's contents, so an edited file leaves its cells' files stale
CYCLE_DIGESTS = "cycle_sha256"


#: the cell parameter holding the digest of the code that computes the cell
#: (:func:`hev_gym.provenance.source_digest` of the core, the baselines, the agents, the
#: experiments and the shipped cycles, which a cell names but does not digest): a cell
#: computed by an earlier or edited hev-gym is stale, not done
CODE_DIGEST = "code_sha256"
#: the parameters that say what a cell was computed from, not which cell it is
_PROVENANCE = (CYCLE_DIGESTS, CODE_DIGEST)


def _code_digest() -> str:
    from hev_gym.provenance import source_digest

    return source_digest("hev_gym", "hev_gym.baselines", "hev_gym.agents",
                         "hev_gym.experiments", "hev_gym.cycles_data")


def _cycle_digests(cycles: Sequence[str]) -> dict[str, str]:
    """path -> digest of each cycle file among ``cycles`` (a shipped cycle is the code's, and
    has none)."""
    from hev_gym.cycles import list_cycles, load_cycle

    shipped = set(list_cycles())
    return {c: load_cycle(Path(c)).samples_sha256() for c in dict.fromkeys(cycles)
            if c not in shipped}


def _digested(p: dict[str, Any], digests: dict[str, str],
              cycles: Sequence[str]) -> dict[str, Any]:
    """``p`` with the digests (of :func:`_cycle_digests`) of the cycle files among its
    ``cycles`` (unchanged when it reads none: the cells of shipped cycles keep their ids)."""
    own = {c: digests[c] for c in dict.fromkeys(cycles) if c in digests}
    return {**p, CYCLE_DIGESTS: own} if own else p


def _checked_cycles(p: dict[str, Any]) -> dict[str, Any]:
    """The cycle files of cell ``p`` loaded (path -> Cycle), each refused if it no longer
    holds the samples the sweep's manifest recorded for it."""
    from hev_gym.cycles import load_cycle

    loaded = {}
    for path, digest in p.get(CYCLE_DIGESTS, {}).items():
        cycle = load_cycle(Path(path))
        if cycle.samples_sha256() != digest:
            raise ParameterError(f"cycle file {path} changed while the sweep ran; run the "
                                 "same command again to recompute the cells of its new trace")
        loaded[path] = cycle
    return loaded


# ------------------------------------------------------------------------ appendix-a
def _appendix_cells(configs: Sequence[str] | None) -> tuple[dict[str, Any], tuple[Cell, ...]]:
    from hev_gym.experiments import appendix_a as aa

    by_upper = {h.upper(): h for h in aa.HYBRIDS}  # c-3 is C-3, as for --config elsewhere
    wanted = aa.HYBRIDS if configs is None else tuple(by_upper.get(c.strip().upper(), c)
                                                      for c in configs)
    bad = [c for c in wanted if c not in aa.HYBRIDS]
    if bad or not wanted:
        raise ParameterError(f"appendix-a: unknown hybrid(s) {', '.join(bad) or '(none)'}; "
                             f"valid: {', '.join(aa.HYBRIDS)}")
    cells = []
    for config in aa.HYBRIDS:  # the thesis' table order, whatever order was asked
        if config in wanted:
            for key in aa.CYCLES:
                cells.append(Cell(_cell_id(config, key), {"group": "sweep", "config": config,
                                                          "cycle": key}))
    if configs is None:
        cells.append(Cell("conventional", {"group": "conventional"}))
        cells.append(Cell("regen", {"group": "regen"}))
    params = {"configs": list(configs) if configs is not None else None}
    return params, tuple(cells)


def _appendix_runs(p: dict[str, Any]):
    from hev_gym.experiments import appendix_a as aa

    runs = [r for r in aa.sweep_runs() if r.group == p["group"]]
    if p["group"] == "sweep":
        runs = [r for r in runs if r.config == p["config"] and r.cycle_key == p["cycle"]]
    return runs


def _appendix_cell(p: dict[str, Any]) -> list[dict[str, Any]]:
    from hev_gym.experiments import appendix_a as aa

    records, _ = aa.run_sweep(_appendix_runs(p))
    return records


def _appendix_rows(done: list[tuple[Cell, Any]]) -> list[dict[str, Any]]:
    return [rec for _, records in done for rec in records]


def _appendix_csv(rows: list[dict[str, Any]]) -> str:
    from hev_gym.experiments import appendix_a as aa

    return aa._csv_text(rows)


# ------------------------------------------------------------------------- benchmark
def _benchmark_fields() -> tuple[str, ...]:
    from hev_gym.experiments.benchmark import RESULT_FIELDS

    return tuple(f for f in RESULT_FIELDS if f != "eval_time_s")


def _benchmark_cells(quick: bool, configs, em_kw: float, train_cycles, test_cycles,
                     controllers, with_dp: bool) -> tuple[dict[str, Any], tuple[Cell, ...]]:
    from hev_gym.experiments.benchmark import SETS, _resolve_controllers, _resolve_sets
    from hev_gym.plant.powertrain import check_em_kw, config_names

    em_kw = check_em_kw("--em-kw", em_kw)
    configs = config_names(configs)
    sets = _resolve_sets(quick, train_cycles, test_cycles)
    ctrls = _resolve_controllers(controllers)
    params = {"quick": bool(quick), "configs": configs, "em_kw": float(em_kw),
              "sets": {k: list(v) for k, v in sets.items()}, "controllers": list(ctrls),
              "with_dp": bool(with_dp)}
    digests = _cycle_digests([c for v in sets.values() for c in v])  # (each file read once)
    cells = []
    for config in configs:
        for set_name in SETS:
            for cycle in sets[set_name]:
                for c in ctrls:
                    cells.append(Cell(_cell_id(config, _kw(em_kw), set_name, cycle, c),
                                      _digested({"config": config, "em_kw": float(em_kw),
                                                 "set": set_name, "cycle": cycle,
                                                 "controller": c, "with_dp": bool(with_dp)},
                                                digests, [cycle])))
    return params, tuple(cells)


def _benchmark_cell(p: dict[str, Any]) -> dict[str, Any]:
    from hev_gym.baselines.evaluate import evaluate
    from hev_gym.experiments.benchmark import SOC_INIT

    cycle = _checked_cycles(p).get(p["cycle"], p["cycle"])  # (the file's digested samples)
    m = evaluate(p["controller"], p["config"], p["em_kw"], cycle, SOC_INIT,
                 with_dp=p["with_dp"])
    return _jsonable(m)


def _benchmark_rows(done: list[tuple[Cell, Any]]) -> list[dict[str, Any]]:
    from hev_gym.experiments.benchmark import _fill_relative

    fields = _benchmark_fields()
    rows = []
    for cell, m in done:
        p = cell.params
        row = {k: m.get(k) for k in fields}
        row.update(controller=p["controller"], seed=None, config=p["config"],
                   em_kw=p["em_kw"], set=p["set"], agent_file=None)
        row["charge_sustaining"] = bool(row["charge_sustaining"])
        row["constraint_violations"] = int(row["constraint_violations"])
        rows.append(row)
    _fill_relative(rows)
    return [_jsonable(r) for r in rows]


def _benchmark_csv(rows: list[dict[str, Any]]) -> str:
    from hev_gym.experiments.benchmark import rows_csv

    return rows_csv(rows, _benchmark_fields())


# ----------------------------------------------------------------------------- train
TRAIN_DEFAULT_TIMESTEPS = 16_384  # one PPO rollout of the shipped settings (32 envs x 512)
TRAIN_FIELDS = ("algo", "config", "em_kw", "seed", "timesteps", "set", "cycle",
                "soc_corrected_fuel_l_per_100km", "fuel_l_per_100km", "delta_soc",
                "charge_sustaining", "trace_missed_s", "policy_sha256", "model")


def _train_cells(algo: str, configs, em_kw: float, seeds, timesteps: int, cycles: str,
                 eval_cycles: str, hyperparams: str | None
                 ) -> tuple[dict[str, Any], tuple[Cell, ...]]:
    from hev_gym.agents.config import load_train_config
    from hev_gym.agents.protocol import resolve_cycles
    from hev_gym.params import MAX_SEED, MAX_TIMESTEPS, check_int
    from hev_gym.plant.powertrain import config_names

    check_int("--timesteps", timesteps, 1, MAX_TIMESTEPS)
    seeds = [check_int("--seeds", s, 0, MAX_SEED)
             for s in (comma_list(seeds) if isinstance(seeds, str) else seeds)]
    if not seeds:
        raise ParameterError(f"--seeds must be integers in [0, {MAX_SEED}], comma-separated "
                             "(e.g. 0,1,2)")
    configs = config_names(configs, example="C-3")
    # the settings themselves go into the manifest (a file named by path could change)
    cfg = load_train_config(algo, hyperparams).to_dict()
    train_c, eval_c = list(resolve_cycles(cycles)), list(resolve_cycles(eval_cycles))
    params = {"algo": algo, "configs": configs, "em_kw": float(em_kw),
              "seeds": list(dict.fromkeys(seeds)), "timesteps": timesteps, "cycles": train_c,
              "eval_cycles": eval_c, "train_config": cfg}
    digests = _cycle_digests([*train_c, *eval_c])  # (each file read once)
    cells = tuple(
        Cell(_cell_id(algo, config, _kw(em_kw), f"s{seed}"),
             _digested({"algo": algo, "config": config, "em_kw": float(em_kw), "seed": seed,
                        "timesteps": timesteps, "cycles": train_c, "eval_cycles": eval_c,
                        "train_config": cfg}, digests, [*train_c, *eval_c]))
        for config in configs for seed in params["seeds"])
    return params, cells


def _policy_digest(model_path: Path) -> str:
    """SHA-256 of the policy's parameters (the zip itself holds timestamps)."""
    import hashlib

    from hev_gym.agents.artifact import load_agent

    agent = load_agent(model_path)
    h = hashlib.sha256()
    for name, tensor in sorted(agent.model.policy.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().numpy().tobytes())
    return h.hexdigest()


#: the owner a sweep records in the run directories it creates (hev_gym.atomic.output_dir)
RUN_DIR_OWNER = "hev-gym sweep"


def _run_dir(p: dict[str, Any], out: Path) -> Path:
    return out / "runs" / _cell_id(p["algo"], p["config"], _kw(p["em_kw"]), f"s{p['seed']}")


def _fresh_run_dir(p: dict[str, Any], out: Path) -> Path:
    """The cell's run directory, empty. One left by an interrupted sweep is cleared of the
    files hev-gym wrote there; one the sweep did not create (e.g. a run of ``hev-gym train``)
    or one holding a user's files is refused, never removed."""
    run_dir = _run_dir(p, out)
    if os.path.lexists(run_dir):
        if not run_dir.is_dir() or created_by(run_dir) != RUN_DIR_OWNER:
            raise OutputError(f"{run_dir} exists and was not made by this sweep (a run of "
                              "`hev-gym train`, or a user's); move it away or choose another "
                              "--out")
        left = remove_owned_tree(run_dir)
        if left:
            raise OutputError(f"{run_dir} holds files hev-gym did not write ("
                              f"{', '.join(str(q.relative_to(run_dir)) for q in left[:3])}"
                              f"{', ...' if len(left) > 3 else ''}); move them away or choose "
                              "another --out")
    return output_dir(run_dir, owner=RUN_DIR_OWNER)


def _train_cell(p: dict[str, Any], out: Path) -> dict[str, Any]:
    from hev_gym.errors import require_extra

    require_extra("train", "stable_baselines3", "torch")
    from hev_gym.agents.train import train

    _checked_cycles(p)  # (train reads the files again, by path)
    run_dir = _fresh_run_dir(p, out)
    res = train(p["algo"], config=p["config"], em_kw=p["em_kw"], cycles=p["cycles"],
                timesteps=p["timesteps"], seed=p["seed"], out=run_dir,
                eval_cycles=p["eval_cycles"], progress=False, tensorboard=False,
                overrides=p["train_config"])
    return _jsonable({"timesteps": res.timesteps, "final_curve": res.final_curve,
                      "policy_sha256": _policy_digest(res.model_path),
                      "model": res.model_path.relative_to(out).as_posix()})


def _train_rows(done: list[tuple[Cell, Any]]) -> list[dict[str, Any]]:
    rows = []
    for cell, r in done:
        p = cell.params
        for c in r["final_curve"]:
            rows.append({"algo": p["algo"], "config": p["config"], "em_kw": p["em_kw"],
                         "seed": p["seed"], "timesteps": r["timesteps"], "set": c["set"],
                         "cycle": c["cycle"], **{k: c.get(k) for k in TRAIN_FIELDS[7:12]},
                         "policy_sha256": r["policy_sha256"], "model": r["model"]})
    return rows


def _train_csv(rows: list[dict[str, Any]]) -> str:
    from hev_gym.experiments.benchmark import rows_csv

    return rows_csv(rows, TRAIN_FIELDS)


# -------------------------------------------------------------------------- registry
def build_sweep(name: str, **options: Any) -> Sweep:
    """The sweep ``name`` with its options (each sweep's own; others are errors).

    * ``appendix-a``: ``configs`` (a subset of the hybrids; default all, plus the
      conventional van and the regenerative-braking cells).
    * ``benchmark``: ``quick``, ``configs`` (C-3,P-4), ``em_kw`` (16), ``train_cycles``,
      ``test_cycles``, ``controllers`` (all baselines), ``with_dp`` (True).
    * ``train``: ``algo`` (ppo), ``configs`` (C-3), ``em_kw``, ``seeds`` (0,1,2),
      ``timesteps`` (16384), ``cycles`` (train), ``eval_cycles`` (test), ``hyperparams``.
    """
    allowed = {
        "appendix-a": {"configs": None},
        "benchmark": {"quick": False, "configs": "C-3,P-4", "em_kw": 16.0,
                      "train_cycles": None, "test_cycles": None, "controllers": None,
                      "with_dp": True},
        "train": {"algo": "ppo", "configs": "C-3", "em_kw": 16.0, "seeds": "0,1,2",
                  "timesteps": TRAIN_DEFAULT_TIMESTEPS, "cycles": "train",
                  "eval_cycles": "test", "hyperparams": None},
    }
    if name not in allowed:
        raise ParameterError(f"unknown sweep {name!r}; valid: {', '.join(SWEEPS)}")
    extra = sorted(k for k, v in options.items() if v is not None and k not in allowed[name])
    if extra:
        raise ParameterError(f"option(s) {', '.join(extra)} do not apply to sweep {name!r}")
    kw = {**allowed[name], **{k: v for k, v in options.items() if v is not None}}
    if name == "appendix-a":
        configs = kw["configs"]
        if isinstance(configs, str):
            configs = comma_list(configs)
        params, cells = _appendix_cells(configs)
        rows, csv = _appendix_rows, _appendix_csv
    elif name == "benchmark":
        params, cells = _benchmark_cells(**kw)
        rows, csv = _benchmark_rows, _benchmark_csv
    else:
        params, cells = _train_cells(**kw)
        rows, csv = _train_rows, _train_csv
    code = _code_digest()
    cells = tuple(Cell(c.id, {**c.params, CODE_DIGEST: code}) for c in cells)
    return Sweep(name, params, cells, rows, csv)


#: the cell function of each sweep: (parameters, output directory) -> JSON-able result
CELL_FUNCTIONS: dict[str, Callable[[dict[str, Any], Path], Any]] = {
    "appendix-a": lambda p, _out: _appendix_cell(p),
    "benchmark": lambda p, _out: _benchmark_cell(p),
    "train": _train_cell,
}


def run_cell(name: str, params: dict[str, Any], out: str) -> tuple[Any, float]:
    """Compute one cell of sweep ``name`` (what a worker runs); returns (result, seconds)."""
    t0 = time.perf_counter()
    result = CELL_FUNCTIONS[name](params, Path(out))
    return _jsonable(result), time.perf_counter() - t0


# ---------------------------------------------------------------------------- backends
Task = tuple[Cell, Any, float]  # a finished cell: (cell, result, seconds)


def _local(name: str, cells: Sequence[Cell], out: Path, workers: int) -> Iterator[Task]:
    for i, (result, secs) in run_unordered(run_cell, [(name, c.params, str(out))
                                                      for c in cells], workers):
        yield cells[i], result, secs


def _check_ray_address(address: str) -> None:
    """Refuse an empty ``--address``, or a ``HOST:PORT`` where nothing listens, in one line
    and at once (``ray.init`` would retry for minutes)."""
    import socket

    if not address.strip():
        raise ParameterError("--address is empty; give the HOST:PORT of a running Ray "
                             "cluster's head, or leave it out for a local instance")
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return  # "auto", "ray://...": Ray's own forms, left to it
    try:
        socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)), timeout=10).close()
    except OSError as exc:
        raise ParameterError(f"--address {address}: no Ray cluster answers there "
                             f"({exc.strerror or exc}); start one (ray start --head) or leave "
                             "--address out for a local instance") from None


def _ray(name: str, cells: Sequence[Cell], out: Path, workers: int,
         address: str | None) -> Iterator[Task]:
    from hev_gym.errors import require_extra

    require_extra("distributed", "ray")
    import ray

    started = False
    if not ray.is_initialized():
        if address is not None:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_cell)
        pending = {remote.remote(name, c.params, str(out)): c for c in cells}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    cell = pending.pop(ref)
                    result, secs = ray.get(ref)
                    yield cell, result, secs
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
    finally:
        if started:
            ray.shutdown()


# ------------------------------------------------------------------------------- run
#: the files of ``DIR`` a sweep writes besides its cells (``results.*`` last)
SWEEP_FILES = ("sweep.json", "run_log.json", "results.csv", "results.json")


def _sans_digests(params: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in params.items() if k not in _PROVENANCE}


def _without_digests(manifest: dict[str, Any]) -> dict[str, Any]:
    """``manifest`` without its cells' digests (:data:`CYCLE_DIGESTS`, :data:`CODE_DIGEST`):
    what names the same sweep (a changed cycle file, or another hev-gym, makes its cells
    stale, not the sweep another)."""
    cells = manifest.get("cells")
    if not isinstance(cells, list):
        return manifest
    return {**manifest, "cells": [
        {**c, "params": _sans_digests(c["params"])}
        if isinstance(c, dict) and isinstance(c.get("params"), dict) else c for c in cells]}


def _read_cell(path: Path, cell: Cell, ours: Callable[[Path], bool]) -> tuple[str, Any]:
    """("done", result) if ``path`` is this cell's complete file as the sweep wrote it there
    (``ours``: :func:`~hev_gym.atomic.owned_in` of its directory); ("stale", why) if it is
    the file of this cell computed on other contents of its cycle files or by another code;
    else ("missing", None)."""
    # a valid file the sweep did not write here (copied, written by hand) vouches for nothing;
    # as a cell still to run, it is then refused (check_outputs), not overwritten
    if not ours(path):
        return "missing", None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return "missing", None
    if not isinstance(doc, dict) or doc.get("id") != cell.id or "result" not in doc or \
            not isinstance(doc.get("params"), dict):
        return "missing", None
    params = json.loads(_dumps(cell.params))
    if doc["params"] == params:
        return "done", doc["result"]
    if _sans_digests(doc["params"]) != _sans_digests(params):
        return "missing", None
    if doc["params"].get(CODE_DIGEST) != params.get(CODE_DIGEST):
        return "stale", "computed by another hev-gym (upgraded, or an edited checkout)"
    return "stale", "their cycle file changed since they ran"


def _utc() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def run_sweep(
    sweep: Sweep,
    out: str | os.PathLike[str],
    *,
    backend: str = "local",
    workers: int = 1,
    address: str | None = None,
    log: Callable[[str], None] | None = None,
) -> SweepResult:
    """Run ``sweep`` into ``out`` (see the module docstring), skipping finished cells.

    :param backend: ``local`` (in this process, or a pool of ``workers`` processes) or
        ``ray`` (one Ray task per cell; ``ray.init(address)`` or a local instance of
        ``workers`` CPUs).
    :param log: called with one line per cell finished.
    :raises SweepInterrupted: on Ctrl-C, after writing the run log; the finished cells stay.
    """
    if backend not in BACKENDS:
        raise ParameterError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    from hev_gym.params import check_int

    # a Ray cluster may have many machines' CPUs; anything else starts processes here
    check_int("--workers", workers, 1, MAX_WORKERS if address is not None else
              max_local_workers())
    if address is not None and backend != "ray":
        raise ParameterError("--address applies to --backend ray only")
    if address is not None:
        _check_ray_address(address)
    say = log or (lambda _line: None)
    t_start = time.perf_counter()
    out = output_dir(Path(out).resolve())
    manifest_path, cells_dir = out / "sweep.json", out / "cells"
    # a user's file where the sweep writes: refused before anything is written or run
    check_outputs(out, SWEEP_FILES)
    if os.path.lexists(cells_dir) and (cells_dir.is_symlink() or not cells_dir.is_dir()):
        raise OutputError(f"{cells_dir} is not a directory the sweep can write its cells "
                          "into; move it away or choose another --out")
    manifest = json.loads(_dumps(sweep.manifest()))
    if manifest_path.exists():
        try:
            old = json.loads(manifest_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            old = None
        if isinstance(old, dict) and old != manifest and \
                _without_digests(old) != _without_digests(manifest):
            raise ParameterError(f"{out} holds another sweep ({old.get('name')!r} with other "
                                 "parameters); choose another --out")

    results: dict[str, Any] = {}
    skipped: list[str] = []
    stale: dict[str, list[str]] = {}  # why -> the cells
    ours = owned_in(cells_dir)  # (no directory yet: nothing is ours)
    for cell in sweep.cells:
        state, result = _read_cell(cells_dir / f"{cell.id}.json", cell, ours)
        if state == "done":
            results[cell.id] = result
            skipped.append(cell.id)
        elif state == "stale":
            stale.setdefault(result, []).append(cell.id)
    todo = [c for c in sweep.cells if c.id not in results]
    check_outputs(cells_dir, [f"{c.id}.json" for c in todo])
    if sweep.name == "train":  # a run directory the sweep may not clear: refused before any run
        for c in todo:
            _fresh_run_dir(c.params, out)
    if todo:  # results.* of earlier cells (e.g. of a cycle file since changed) vouch no more
        for name in ("results.json", "results.csv"):
            remove_output(out / name)
    _atomic_write(manifest_path, _dumps(manifest))
    cells_dir.mkdir(exist_ok=True)
    own = {temporary_name(cells_dir / f"{c.id}.json").name.rsplit("-", 1)[0]
           for c in sweep.cells}
    for leftover in cells_dir.glob(".*.tmp-*"):  # a killed process's unfinished write of a cell
        stem, _, pid = leftover.name.rpartition("-")
        if stem in own and pid.isdigit():  # (any other file is a user's: kept)
            leftover.unlink(missing_ok=True)

    entry: dict[str, Any] = {
        "started_utc": _utc(), "backend": backend, "workers": workers, "address": address,
        "host": platform.node(), "pid": os.getpid(), "skipped": skipped, "cells_s": {},
    }
    say(f"sweep {sweep.name}: {len(sweep.cells)} cells, {len(skipped)} already done, "
        f"{len(todo)} to run ({backend})")
    for why, ids in stale.items():
        say(f"{len(ids)} finished cell(s) to run again: {why} (e.g. {ids[0]})")
    computed: list[str] = []
    interrupted = completed = False
    try:
        tasks = _local(sweep.name, todo, out, workers) if backend == "local" else \
            _ray(sweep.name, todo, out, workers, address)
        try:
            for cell, result, secs in tasks:
                _atomic_write(cells_dir / f"{cell.id}.json",
                              _dumps({"id": cell.id, "params": cell.params, "result": result}))
                results[cell.id] = json.loads(_dumps(result))
                computed.append(cell.id)
                entry["cells_s"][cell.id] = round(secs, 3)
                say(f"[{len(results)}/{len(sweep.cells)}] {cell.id} ({secs:.2f} s)")
        except KeyboardInterrupt:
            interrupted = True
        finally:
            tasks.close()  # cancels what is still queued (and stops a Ray instance it started)
        if not interrupted:
            rows = sweep.rows([(c, results[c.id]) for c in sweep.cells])
            _atomic_write(out / "results.csv", sweep.csv(rows))
            _atomic_write(out / "results.json", _dumps({"format": FORMAT, "name": sweep.name,
                                                        "parameters": sweep.params,
                                                        "rows": rows}))
            completed = True  # (only once results.* are written)
    finally:
        entry["finished_utc"] = _utc()
        entry["wall_time_s"] = round(time.perf_counter() - t_start, 3)
        entry["completed"] = completed
        _append_log(out / "run_log.json", entry)
    if interrupted:
        raise SweepInterrupted(
            f"interrupted with {len(results)}/{len(sweep.cells)} cells done (kept in "
            f"{cells_dir}); run the same command again to resume")
    return SweepResult(out=out, name=sweep.name, cells=len(sweep.cells),
                       computed=tuple(computed), skipped=tuple(skipped),
                       wall_time_s=time.perf_counter() - t_start,
                       files=(out / "results.csv", out / "results.json"))


def _append_log(path: Path, entry: dict[str, Any]) -> None:
    try:
        log = json.loads(path.read_text(encoding="utf-8"))
        runs = log["runs"] if isinstance(log, dict) and isinstance(log.get("runs"), list) \
            else []
    except (OSError, ValueError):
        runs = []
    _atomic_write(path, json.dumps({"runs": [*runs, entry]}, indent=1) + "\n")
