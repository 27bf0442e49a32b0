"""The benchmark's report: Markdown, self-contained HTML and figures from its results.

The report is a list of blocks (headings, paragraphs, tables, figures) rendered twice: as
Markdown (``report.md``; figures linked from ``figures/``) and as HTML (``report.html``; the
same figures embedded as base64 PNG, inline CSS, no reference to anything outside the file).
``headline.md`` is the headline section alone. matplotlib (the ``plot`` extra) is imported only
to draw the figures; without it the report says so and keeps every table.
"""

from __future__ import annotations

import base64
import html
import io
import math
import re
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hev_gym.atomic import remove_output
from hev_gym.experiments.benchmark import (
    SETS,
    TARGETS,
    TRACE_CONTROLLERS,
    _atomic_write,
    agent_controller,
    is_agent,
    results_csv,
)
from hev_gym.experiments.processes import WorkerPool

Block = tuple  # ("h", level, text) | ("p", text) | ("table", header, rows) | ("fig", name, caption)

_COLOURS = {agent_controller("ema_gen"): "#1f77b4", agent_controller("power_split"): "#9467bd",
            "dp": "#2ca02c", "thesis": "#d62728", "aecms-split": "#ff7f0e"}
#: how the report names the tracks
TRACK_LABELS = {"ema_gen": "(EMA, GEN)", "power_split": "power split"}
_RPM_PER_RADPS = 60.0 / (2.0 * math.pi)


# ---------------------------------------------------------------------------- formatting
def _num(x: Any, digits: int = 3, signed: bool = False) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:+.{digits}f}" if signed else f"{x:.{digits}f}"


def fmt_stat(s: dict[str, Any] | None, digits: int = 3, signed: bool = False,
             unit: str = "") -> str:
    """``mean`` (one value) or ``mean ± std (min–max)`` (several seeds)."""
    if s is None or s.get("mean") is None:
        return "–"
    text = _num(s["mean"], digits, signed) + unit
    if s.get("n", 0) > 1:
        text += (f" ± {_num(s['std'], digits)} ({_num(s['min'], digits, signed)}–"
                 f"{_num(s['max'], digits, signed)})")
    return text


def _label(controller: str, agents: Sequence[Any]) -> str:
    if not is_agent(controller):
        return controller
    mine = [a for a in agents if a.controller == controller]
    algos = sorted({a.algo for a in mine})
    kinds = sorted({a.action_type for a in mine} - {a.track for a in mine})  # if not implied
    n = len(mine)
    return (f"{controller} ({'/'.join(a.upper() for a in algos)}, "
            + "".join(f"{k}, " for k in kinds) + f"{n} seed{'s' if n != 1 else ''})")


def _track_cell(s: dict[str, Any] | None) -> str:
    return TRACK_LABELS.get(s.get("track"), str(s.get("track"))) if s else "–"


def _mean_of_sets(doc, config, controller, metric="percent_above_dp") -> float | None:
    """The mean of the train set's and the test set's mean of ``metric`` (None if a set has
    none): the headline's ranking key."""
    means = []
    for set_name in SETS:
        s = _summary(doc, config, set_name, controller)
        means.append(s[metric]["mean"] if s else None)
    return None if any(m is None for m in means) else float(np.mean(means))


# ---------------------------------------------------------------------------- blocks
def _summary(doc, config, set_name, controller):
    for s in doc["summaries"]:
        if (s["config"], s["set"], s["controller"]) == (config, set_name, controller):
            return s
    return None


def _controllers(doc: dict[str, Any]) -> list[str]:
    return list(doc["settings"]["controllers"])


def _ranked(doc: dict[str, Any], config: str) -> list[str]:
    """Controllers by % above DP (the protocol's comparison at equal final SOC), the mean of
    the train set's mean and the test set's mean; a controller without it last."""

    def key(c: str) -> float:
        m = _mean_of_sets(doc, config, c)
        return math.inf if m is None else m

    present = [c for c in _controllers(doc) if any(
        _summary(doc, config, s, c) for s in SETS)]
    return sorted(present, key=key)


def _pair(doc, config, controller, metric="percent_above_dp") -> str:
    cells = []
    for set_name in SETS:
        s = _summary(doc, config, set_name, controller)
        cells.append(fmt_stat(s[metric] if s else None, 1, signed=True))
    return " / ".join(cells)


def best_lines(doc: dict[str, Any], config: str, agents: Sequence[Any]) -> str:
    """The headline's sentence: the best causal controller (the least mean of the two sets'
    mean % above DP among those that do not know the cycle in advance, DP excluded) and
    each track's agents."""
    tracks = doc["settings"].get("tracks") or {}

    def causal(c: str) -> bool:
        s = next((_summary(doc, config, x, c) for x in SETS if _summary(doc, config, x, c)),
                 None)
        return s is not None and s.get("knows_cycle") is False

    ranked = [c for c in _ranked(doc, config)
              if causal(c) and _mean_of_sets(doc, config, c) is not None]
    parts = []
    if ranked:
        best = ranked[0]
        s = _summary(doc, config, SETS[0], best)
        parts.append(f"**Best causal controller**: {_label(best, agents)} ({_track_cell(s)} "
                     f"track), {_pair(doc, config, best)} % above DP (train / test)")
    else:
        parts.append("**Best causal controller**: none ran on both sets")
    per_track = []
    for track in tracks:
        c = agent_controller(track)
        label = TRACK_LABELS.get(track, track)
        if any(_summary(doc, config, x, c) for x in SETS):
            per_track.append(f"{label}: {_label(c, agents)}, {_pair(doc, config, c)} % above DP, "
                             f"{_pair(doc, config, c, 'percent_above_own_dp')} % above its "
                             "own DP")
        else:
            per_track.append(f"{label}: none")
    parts.append("**Best agent of each track** — " + "; ".join(per_track))
    return ". ".join(parts) + "."


def headline_blocks(doc: dict[str, Any], agents: dict[str, list[Any]]) -> list[Block]:
    st = doc["settings"]
    blocks: list[Block] = [("h", 2, "Headline")]
    sets = st["sets"]
    blocks.append(("p",
        f"Mean over each set's cycles, {st['em_kw']:g} kW machines, one deterministic "
        f"episode per cycle from SOC {st['soc_init']:g}. Train: {', '.join(sets['train'])}; "
        f"test (never seen in training): {', '.join(sets['test'])}. Agents: mean ± std over "
        "seeds (min–max). *Track*: the action space the controller decides in — the thesis' "
        "(EMA, GEN) or the machine/engine power split. *Knows cycle*: tuned on or planned "
        "over the evaluated cycle in advance (not causal). *% above DP*: fuel against the "
        "power-split DP's least fuel ending at the run's own final SOC (the evaluation "
        "protocol: the one optimum); *% above own DP*: the same against DP over the "
        "controller's own action space (the (EMA, GEN) grid's for that track, which "
        "continuous EMA and GEN can beat). *CS*: charge-sustaining runs (|ΔSOC| ≤ 0.01); "
        "*viol.*: seconds the powertrain could not follow the trace (the fuel of demand "
        "not met is saved). Ranked by % above DP, the mean of the two sets' means."))
    for config in st["configs"]:
        blocks.append(("h", 3, f"{config}, {st['em_kw']:g} kW"))
        if not agents.get(config):
            blocks.append(("p", f"No trained agent for {config} at {st['em_kw']:g} kW "
                                f"({_agent_source(doc)}): baselines only."))
        blocks.append(("p", best_lines(doc, config, agents.get(config, []))))
        header = ["controller", "track", "knows cycle"]
        for set_name in SETS:
            header += [f"{set_name}: SOC-corr. fuel [L/100 km]", f"{set_name}: % above DP",
                       f"{set_name}: % above own DP", f"{set_name}: CS", f"{set_name}: viol."]
        rows = []
        for c in _ranked(doc, config):
            first = next((_summary(doc, config, x, c) for x in SETS
                          if _summary(doc, config, x, c)), None)
            knows = first.get("knows_cycle") if first else None
            cells = [_label(c, agents.get(config, [])), _track_cell(first),
                     "–" if knows is None else ("yes" if knows else "no")]
            for set_name in SETS:
                s = _summary(doc, config, set_name, c)
                if s is None:
                    cells += ["–"] * 5
                    continue
                cells += [fmt_stat(s["soc_corrected_fuel_l_per_100km"]),
                          fmt_stat(s["percent_above_dp"], 1, signed=True),
                          fmt_stat(s["percent_above_own_dp"], 1, signed=True),
                          f"{s['charge_sustaining']}/{s['runs']}",
                          str(s["constraint_violations"])]
            rows.append(cells)
        blocks.append(("table", header, rows))
    return blocks


def _agent_source(doc: dict[str, Any]) -> str:
    src = doc["settings"]["agents_source"]
    return "none shipped in hev_gym/agents/pretrained/" if src == "pretrained" else \
        f"none in {src}"


def check_blocks(doc: dict[str, Any]) -> list[Block]:
    blocks: list[Block] = [("h", 2, "Target checks")]
    blocks.append(("p",
        f"Computed from the table, not asserted. *vs DP*: the agents' SOC-corrected fuel "
        f"against DP's charge-sustaining optimum on the same cycle, % above, mean over the "
        f"set's cycles and over seeds (targets: ≤ {TARGETS['dp']['train']:g} % on the "
        f"training cycles, ≤ {TARGETS['dp']['test']:g} % on the test cycles). *vs thesis*: "
        f"SOC-corrected fuel saved against the thesis' power manager (table for the cycle), "
        f"% (target: ≥ {TARGETS['thesis']:g} % on both sets). *Margin*: how far inside (+) "
        "or outside (−) the target."))
    if not any(doc["agents"].values()):
        blocks.append(("p", "**No trained agents were found, so no target can be checked.** "
                            f"({_agent_source(doc)}; benchmark your own with `hev-gym "
                            "benchmark --agents DIR`.)"))
    rows = []
    for c in doc["checks"]:
        if c["metric"] == "charge_sustaining":
            measured = "–" if c["measured"] is None else c["detail"]
            margin = "–" if c["margin"] is None else f"{c['margin']:+d} runs"
        else:
            measured = "–" if c["measured"] is None else f"{c['measured']:+.2f} %"
            margin = "–" if c["margin"] is None else f"{c['margin']:+.2f} %"
        status = {"PASS": "**PASS**", "MISS": "**MISS**"}.get(c["status"], c["status"])
        detail = "" if c["metric"] == "charge_sustaining" and c["measured"] is not None \
            else c["detail"]
        rows.append([c["config"], c["set"], c["check"], c["target"], measured, margin,
                     status, detail])
    blocks.append(("table", ["config", "set", "check", "target", "measured", "margin",
                             "result", "note"], rows))
    return blocks


def cycle_blocks(doc: dict[str, Any], agents: dict[str, list[Any]]) -> list[Block]:
    st = doc["settings"]
    blocks: list[Block] = [("h", 2, "Per cycle")]
    blocks.append(("p",
        "One deterministic episode per controller and cycle (agents: mean ± std over seeds, "
        "min–max). *% above DP*: at the run's own final SOC (raw fuel); *% above own DP*: the "
        "same against DP over the controller's own action space; *vs DP (SOC-corr.)*: "
        "SOC-corrected fuel against DP's charge-sustaining run; *vs thesis*: SOC-corrected "
        "fuel saved against `thesis`."))
    stats = {(s["controller"], s["config"], s["cycle"]): s for s in doc["cycle_stats"]}
    for config in st["configs"]:
        blocks.append(("h", 3, config))
        rows = []
        order = _ranked(doc, config)
        for set_name in SETS:
            for cycle in st["sets"][set_name]:
                for c in order:
                    rs = [r for r in doc["rows"] if (r["config"], r["cycle"], r["controller"])
                          == (config, cycle, c)]
                    if not rs:
                        continue
                    if is_agent(c):
                        s = stats[(c, config, cycle)]
                        cells = [fmt_stat(s["soc_corrected_fuel_l_per_100km"]),
                                 fmt_stat(s["fuel_l_per_100km"]),
                                 fmt_stat(s["delta_soc"], 3, signed=True),
                                 f"{s['charge_sustaining']}/{s['runs']}",
                                 str(s["constraint_violations"]),
                                 fmt_stat(s["percent_above_dp"], 1, signed=True),
                                 fmt_stat(s["percent_above_own_dp"], 1, signed=True),
                                 fmt_stat(s["percent_above_dp_soc_corrected"], 1, signed=True),
                                 fmt_stat(s["percent_better_than_thesis"], 1, signed=True)]
                    else:
                        r = rs[0]
                        cells = [_num(r["soc_corrected_fuel_l_per_100km"]),
                                 _num(r["fuel_l_per_100km"]),
                                 _num(r["delta_soc"], 3, signed=True),
                                 "yes" if r["charge_sustaining"] else "no",
                                 str(r["constraint_violations"]),
                                 _num(r["percent_above_dp"], 1, signed=True),
                                 _num(r.get("percent_above_own_dp"), 1, signed=True),
                                 _num(r["percent_above_dp_soc_corrected"], 1, signed=True),
                                 _num(r["percent_better_than_thesis"], 1, signed=True)]
                    rows.append([set_name, cycle, _label(c, agents.get(config, [])), *cells])
        blocks.append(("table", ["set", "cycle", "controller", "SOC-corr. fuel [L/100 km]",
                                 "fuel [L/100 km]", "ΔSOC", "CS", "viol.", "% above DP",
                                 "% above own DP", "vs DP (SOC-corr.) [%]", "vs thesis [%]"],
                        rows))
    return blocks


def build_blocks(doc: dict[str, Any], agents: dict[str, list[Any]],
                 figures: list[tuple[str, str]], figure_note: str | None
                 ) -> tuple[list[Block], list[Block]]:
    """(the whole report, the headline section) as blocks."""
    st = doc["settings"]
    mode = "quick" if st["quick"] else "full"
    blocks: list[Block] = [("h", 1, "hev-gym benchmark")]
    commit = doc.get("commit") or "unknown commit"
    blocks.append(("p",
        f"hev-gym {doc['hev_gym_version']} ({commit}), {doc['created_utc']}; {mode} run "
        f"({'`' + doc['command'] + '`' if doc.get('command') else 'Python API'}). "
        f"Configurations {', '.join(st['configs'])} at {st['em_kw']:g} kW; controllers "
        f"{', '.join(st['controllers'])}; DP "
        f"{', '.join(f'{k} {v}' for k, v in st['dp_grid'].items())}."))
    lines = []
    for config in st["configs"]:
        found = agents.get(config, [])
        if found:
            desc = ", ".join(f"s{a.seed} ({a.algo}, {a.metadata.get('timesteps', '?')} steps)"
                             for a in found)
            lines.append(f"{config}: {desc} from {_agent_dir(doc)}")
            for a in found:
                seen = sorted(set(a.metadata.get("train_cycles") or [])
                              & set(st["sets"]["test"]))
                if seen:
                    lines.append(f"warning: {config} s{a.seed} was trained on "
                                 f"{', '.join(seen)}, a test cycle here: its test results are "
                                 "not held-out")
        else:
            lines.append(f"{config}: no agents found ({_agent_source(doc)})")
    if doc.get("agents_note"):
        lines.append(doc["agents_note"])
    blocks.append(("p", "Agents — " + "; ".join(lines) + "."))
    head = headline_blocks(doc, agents)
    blocks += head
    blocks += check_blocks(doc)
    blocks += cycle_blocks(doc, agents)
    blocks.append(("h", 2, "Figures"))
    if figure_note:
        blocks.append(("p", figure_note))
    for name, caption in figures:
        blocks.append(("fig", name, caption))
    blocks.append(("h", 2, "Replay check"))
    rc = doc["replay_checks"]
    worst = max((max(r["soc_max_rel"], r["step_fuel_max_rel"], r["total_fuel_rel"])
                 for r in rc), default=None)
    blocks.append(("p",
        "The traces are the recorded actions of each env episode replayed through the plant "
        f"(`CycleStepper`, full outputs); {len(rc)} replays, largest relative difference from "
        "the env's own SOC and fuel: "
        + ("–" if worst is None else f"{worst:.1e}") + "."))
    blocks.append(("p", "Protocol, metrics and how to benchmark your own agents: "
                        "docs/benchmark.md."))
    return blocks, [("h", 1, "hev-gym benchmark: headline"), *head[1:]]


def _agent_dir(doc: dict[str, Any]) -> str:
    src = doc["settings"]["agents_source"]
    return "the shipped agents" if src == "pretrained" else src


# ---------------------------------------------------------------------------- rendering
def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def to_markdown(blocks: list[Block]) -> str:
    out = []
    for b in blocks:
        if b[0] == "h":
            out += ["#" * b[1] + " " + b[2], ""]
        elif b[0] == "p":
            out += [b[1], ""]
        elif b[0] == "table":
            _, header, rows = b
            out.append("| " + " | ".join(_md_cell(h) for h in header) + " |")
            out.append("|" + "---|" * len(header))
            out += ["| " + " | ".join(_md_cell(c) for c in r) + " |" for r in rows]
            out.append("")
        elif b[0] == "fig":
            _, name, caption = b
            out += [f"![{caption}](figures/{name})", "", f"*{caption}*", ""]
    return "\n".join(out).rstrip() + "\n"


def _inline_html(text: str) -> str:
    t = html.escape(str(text), quote=False)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    t = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", t)
    return re.sub(r"\*([^*]+)\*", r"<em>\1</em>", t)


_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Helvetica, Arial, sans-serif;
       max-width: 1200px; margin: 2em auto; padding: 0 1em; color: #222; line-height: 1.45; }
h1, h2, h3 { line-height: 1.2; } h2 { border-bottom: 1px solid #ddd; padding-bottom: .2em; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.88em; }
th, td { border: 1px solid #ccc; padding: .25em .5em; text-align: right; }
th { background: #f3f3f3; } td:first-child, th:first-child { text-align: left; }
tr:nth-child(even) td { background: #fafafa; }
code { background: #f3f3f3; padding: 0 .2em; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-style: italic; color: #555; }
"""


def to_html(blocks: list[Block], figure_png: dict[str, bytes], title: str) -> str:
    out = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
           f"<title>{html.escape(title)}</title>", f"<style>{_CSS}</style>", "</head>",
           "<body>"]
    for b in blocks:
        if b[0] == "h":
            out.append(f"<h{b[1]}>{_inline_html(b[2])}</h{b[1]}>")
        elif b[0] == "p":
            out.append(f"<p>{_inline_html(b[1])}</p>")
        elif b[0] == "table":
            _, header, rows = b
            out.append("<table><thead><tr>"
                       + "".join(f"<th>{_inline_html(h)}</th>" for h in header)
                       + "</tr></thead><tbody>")
            out += ["<tr>" + "".join(f"<td>{_inline_html(c)}</td>" for c in r) + "</tr>"
                    for r in rows]
            out.append("</tbody></table>")
        elif b[0] == "fig":
            _, name, caption = b
            data = base64.b64encode(figure_png[name]).decode("ascii")
            out.append(f'<figure><img alt="{html.escape(caption)}" '
                       f'src="data:image/png;base64,{data}">'
                       f"<figcaption>{_inline_html(caption)}</figcaption></figure>")
    out += ["</body>", "</html>"]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------- figures
def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    return buf.getvalue()


#: the margins of every figure [inches]: left (tick labels and the y label), right, bottom
#: (tick labels and the x label), top (a title)
_MARGINS_IN = (0.75, 0.15, 0.55, 0.32)


def _figure_grid(w: float, h: float, rows: int, cols: int, wgap_in: float, hgap_in: float,
                 **subplots: Any) -> tuple[Any, Any]:
    """A ``w`` x ``h`` inch figure and its ``rows`` x ``cols`` axes (``Figure.subplots``
    with ``subplots``), the axes' gaps ``wgap_in`` / ``hgap_in`` and the margins
    (:data:`_MARGINS_IN`) fixed in inches. Fixed, not a layout engine's: constrained layout
    measures every tick label of every axes, a large part of a figure's time
    (``benchmarks/bench_report.py``)."""
    from matplotlib.figure import Figure  # no pyplot: no global backend or state

    left, right, bottom, top = _MARGINS_IN
    aw = (w - left - right - (cols - 1) * wgap_in) / cols  # one axes' size
    ah = (h - bottom - top - (rows - 1) * hgap_in) / rows
    fig = Figure(figsize=(w, h))
    axes = fig.subplots(rows, cols, gridspec_kw={
        "left": left / w, "right": 1 - right / w, "bottom": bottom / h, "top": 1 - top / h,
        "wspace": wgap_in / aw, "hspace": hgap_in / ah}, **subplots)
    return fig, axes


def learning_curve_figure(config: str, agents: Sequence[Any],
                          doc: dict[str, Any] | None = None) -> tuple[Any, list[str]]:
    """Mean SOC-corrected fuel over the training and the test cycles vs step, per seed, from
    each agent's ``<stem>.curve.csv`` (None when no agent has one), and notes. Where a
    curve's cycles are the benchmark's set, DP's and the thesis' means on it are drawn too."""
    from hev_gym.agents.artifact import curve_path
    from hev_gym.agents.train import read_curve

    curves, notes = [], []
    for a in agents:
        p = curve_path(a.path)
        if not p.is_file():
            notes.append(f"{config} s{a.seed}: no learning curve ({p.name} not found)")
            continue
        try:
            rows = read_curve(p)
        except (KeyError, ValueError) as exc:
            notes.append(f"{config} s{a.seed}: {p.name} unreadable ({type(exc).__name__}: "
                         f"{exc})")
            continue
        curves.append((a, rows))
    if not curves:
        return None, notes
    # the top row against training steps, the bottom row against the training's wall-clock
    # seconds (``wall_time_s``; a curve without that column has none)
    fig, grid = _figure_grid(10, 7.0, 2, 2, wgap_in=0.25, hgap_in=0.85, sharey=True)
    for row, x_key in zip(grid, ("step", "wall_time_s"), strict=True):
        for ax, set_name in zip(row, SETS, strict=True):
            for k, (a, rows) in enumerate(curves):  # (one colour per agent in every panel)
                steps = sorted({r["step"] for r in rows if r["set"] == set_name})
                at = {s: [r for r in rows if r["set"] == set_name and r["step"] == s]
                      for s in steps}
                xs = [float(at[s][0][x_key]) for s in steps]
                if not steps or not all(np.isfinite(xs)):
                    continue
                mean = [np.mean([r["soc_corrected_fuel_l_per_100km"] for r in at[s]])
                        for s in steps]
                ax.plot(xs, mean, marker="o", ms=3, color=f"C{k}",
                        label=f"s{a.seed} ({a.algo}, {TRACK_LABELS.get(a.track, a.track)})")
            seen = {r["cycle"] for _, rows in curves for r in rows if r["set"] == set_name}
            if doc is not None and seen and seen == set(doc["settings"]["sets"][set_name]):
                for c in ("dp", "thesis"):
                    ref = _summary(doc, config, set_name, c)
                    m = ref["soc_corrected_fuel_l_per_100km"]["mean"] if ref else None
                    if m is not None:
                        ax.axhline(m, color=_COLOURS[c], ls="--", lw=1,
                                   label=f"{c} (benchmark)")
            ax.set_title(f"{config}: {set_name} cycles (the run's own)")
            ax.set_xlabel("training step" if x_key == "step"
                          else "training wall-clock time [s]")
            if x_key == "step":  # (steps in the hundred thousands: a shared power of ten)
                ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
            ax.grid(alpha=0.3)
    axes = grid[0]
    grid[1][0].set_ylabel("mean SOC-corrected fuel [L/100 km]")
    axes[0].set_ylabel("mean SOC-corrected fuel [L/100 km]")
    axes[0].legend(fontsize=8)
    return fig, notes


def _trace_controllers(config: str, traces: dict) -> list[str]:
    """The controllers drawn for ``config``: each track's agent, then the traced baselines."""
    have = {c for (cfg, _, c) in traces if cfg == config}
    agents = sorted(c for c in have if is_agent(c))
    return [*agents, *(c for c in TRACE_CONTROLLERS if c in have)]


def _trace_items(config: str, traces: dict, cycles: dict[str, str]):
    for set_name in SETS:
        for c in _trace_controllers(config, traces):
            t = traces.get((config, set_name, c))
            if t is not None:
                yield set_name, cycles[set_name], c, t


def soc_figure(config: str, traces: dict, cycles: dict[str, str]):
    fig, axes = _figure_grid(11, 3.6, 1, 2, wgap_in=0.8, hgap_in=0.0)
    for ax, set_name in zip(axes, SETS, strict=True):
        for _, _, c, t in [x for x in _trace_items(config, traces, cycles) if x[0] == set_name]:
            ax.plot(t.time_s, t.soc, color=_COLOURS.get(c), lw=1.2, label=c)
        ax.set_title(f"{config}: {cycles[set_name]} ({set_name})")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("SOC")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return fig


def power_split_figure(config: str, traces: dict, cycles: dict[str, str]):
    ctrls = _trace_controllers(config, traces)
    fig, axes = _figure_grid(12, 2.3 * len(ctrls) + 0.6, len(ctrls), 2, wgap_in=0.8,
                             hgap_in=0.35, squeeze=False, sharex="col")
    for i, c in enumerate(ctrls):
        for j, set_name in enumerate(SETS):
            ax = axes[i, j]
            t = traces.get((config, set_name, c))
            if t is None:
                ax.set_axis_off()
                continue
            x = t.time_s[1:]
            ax.plot(x, t.wheel_power_w / 1e3, color="0.7", lw=0.8, label="wheels (demand)")
            ax.plot(x, t.engine_power_w / 1e3, color="#ff7f0e", lw=0.9, label="engine")
            ax.plot(x, t.machine_power_w / 1e3, color="#1f77b4", lw=0.9,
                    label="machines (+ motoring)")
            ax.plot(x, -t.friction_brake_w / 1e3, color="#7f7f7f", lw=0.9, ls="--",
                    label="friction brakes (−)")
            ax.set_title(f"{c}: {cycles[set_name]} ({set_name})", fontsize=9)
            ax.set_ylabel("power [kW]")
            ax.grid(alpha=0.3)
            if i == len(ctrls) - 1:
                ax.set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7, ncol=2)
    return fig


def operating_points_figure(config: str, traces: dict, cycles: dict[str, str]):
    from hev_gym.plant.engine import default_engine

    eng = default_engine()
    ctrls = _trace_controllers(config, traces)
    speed = np.linspace(eng.idle_speed_radps, eng.max_speed_radps, 120)
    tmax = np.asarray(eng.max_torque_nm(speed), dtype=float)
    frac = np.linspace(0.02, 1.0, 100)
    s_grid = np.repeat(speed[None, :], frac.size, axis=0)
    t_grid = frac[:, None] * tmax[None, :]
    power_kw = s_grid * t_grid / 1e3
    bsfc = np.asarray(eng.fuel_rate_gps(s_grid, t_grid), dtype=float) * 3600.0 / power_kw
    fig, grid = _figure_grid(4.2 * len(ctrls), 3.8, 1, len(ctrls), wgap_in=0.35, hgap_in=0.0,
                             sharey=True, squeeze=False)
    axes = grid[0]
    levels = np.unique(np.percentile(bsfc[bsfc < np.inf], [1, 5, 10, 20, 35, 50, 70, 85]))
    rpm = speed * _RPM_PER_RADPS
    cs = None
    for ax, c in zip(axes, ctrls, strict=True):
        cs = ax.contour(s_grid * _RPM_PER_RADPS, t_grid, bsfc, levels=np.round(levels),
                        colors="0.55", linewidths=0.7)
        ax.clabel(cs, fmt="%d", fontsize=6)
        ax.plot(rpm, tmax, color="k", lw=1.2, label="full load")
        for marker, set_name in zip(("o", "^"), SETS, strict=True):
            t = traces.get((config, set_name, c))
            if t is None:
                continue
            on = t.engine_on & (t.engine_torque_nm > 0)
            ax.scatter(t.engine_speed_radps[on] * _RPM_PER_RADPS, t.engine_torque_nm[on],
                       s=5, alpha=0.35, marker=marker, color=_COLOURS.get(c),
                       label=f"{cycles[set_name]} ({int(on.sum())} s)")
        ax.set_title(f"{config}: {c}", fontsize=10)
        ax.set_xlabel("engine speed [rpm]")
        ax.grid(alpha=0.2)
        ax.legend(fontsize=7, loc="upper right")
    axes[0].set_ylabel("engine torque [N·m]  (contours: BSFC [g/kWh])")
    return fig


def draw_figure(kind: str, *args: Any) -> tuple[bytes | None, list[str]]:
    """One figure of ``kind`` (:data:`_FIGURES`) as PNG bytes (None: nothing to draw) and
    its notes; in this process or a worker's."""
    if kind == "learning_curves":
        fig, notes = learning_curve_figure(*args)
    else:
        fig, notes = _FIGURES[kind](*args), []
    return (None if fig is None else _png(fig)), notes


_FIGURES = {"soc": soc_figure, "power_split": power_split_figure,
            "operating_points": operating_points_figure}
_DRAWING_ORDER = ("power_split", "operating_points", "learning_curves", "soc")


#: the figures of one configuration, in report order: its agents' learning curves (when it
#: has agents), then its traced runs' figures (when it has traced runs)
AGENT_FIGURES = ("learning_curves",)
TRACE_FIGURES = ("soc", "power_split", "operating_points")


def figure_kinds(configs: Sequence[str], agent_configs: Collection[str],
                 traced_configs: Collection[str]) -> list[tuple[str, str, str]]:
    """(kind, configuration, file name in ``figures/``) of each figure of a report of
    ``configs``, in report order; the one place that names them."""
    return [(kind, config, f"{kind}_{config}.png") for config in configs
            for kind in (*(AGENT_FIGURES if config in agent_configs else ()),
                         *(TRACE_FIGURES if config in traced_configs else ()))]


def figure_names(configs: Sequence[str], agent_configs: Collection[str],
                 traced_configs: Collection[str]) -> list[str]:
    """The file names the report's figures may have (:func:`figure_kinds`): a run checks,
    before it starts, that none is a user's file."""
    return [name for _, _, name in figure_kinds(configs, agent_configs, traced_configs)]


def figure_jobs(doc: dict[str, Any], agents: dict[str, list[Any]],
                traces: dict) -> list[tuple[str, str, tuple[Any, ...]]]:
    """The report's figures to draw, in report order: (file name, caption, the arguments of
    :func:`draw_figure`). ``doc`` needs only its settings and (for the learning curves'
    reference lines) the summaries of the runs' own metrics: no figure needs DP."""
    st = doc["settings"]
    cycles = st["trace_cycles"]
    jobs: list[tuple[str, str, tuple[Any, ...]]] = []
    kinds = figure_kinds(st["configs"], {c for c, found in agents.items() if found},
                         {k[0] for k in traces})
    for kind, config, name in kinds:
        found = agents.get(config, [])
        drawn = _trace_controllers(config, traces)
        who = (" vs ".join(drawn) + (" (agents: the lowest seed of each track)" if found
                                     else " (no agent)"))
        own = {k: v for k, v in traces.items() if k[0] == config}
        caption, args = {
            "learning_curves": (
                f"{config}: learning curves — mean SOC-corrected fuel over the run's "
                "training and test cycles (from SOC 0.8) vs training step, per seed",
                ("learning_curves", config, found, doc)),
            "soc": (
                f"{config}: SOC on {cycles['train']} (train) and {cycles['test']} (test), "
                f"{who}", ("soc", config, own, cycles)),
            "power_split": (
                f"{config}: power split — engine (crank), machines (shaft, + motoring) and "
                f"friction brakes, with the wheels' demand, {who}",
                ("power_split", config, own, cycles)),
            "operating_points": (
                f"{config}: engine operating points (fuelled seconds with torque > 0) over "
                f"the default engine's BSFC map, {who}",
                ("operating_points", config, own, cycles)),
        }[kind]
        jobs.append((name, caption, args))
    return jobs


def drawing_order(jobs: Sequence[tuple[str, str, tuple[Any, ...]]]) -> list[int]:
    """The indices of ``jobs`` (:func:`figure_jobs`), the costliest kinds first, so that no
    worker is left drawing one while the others idle (``benchmarks/bench_report.py``: power
    split and operating points take the longest)."""
    return sorted(range(len(jobs)), key=lambda k: _DRAWING_ORDER.index(jobs[k][2][0]))


def collect_figures(jobs: Sequence[tuple[str, str, tuple[Any, ...]]],
                    drawn: Sequence[tuple[bytes | None, list[str]] | None],
                    ) -> tuple[dict[str, bytes], list[tuple[str, str]], list[str]]:
    """The figures drawn for ``jobs`` (``drawn[i]``: :func:`draw_figure` of ``jobs[i]``) as
    PNG bytes by file name, (name, caption) in report order, and notes."""
    png: dict[str, bytes] = {}
    captions: list[tuple[str, str]] = []
    notes: list[str] = []
    for (name, caption, _), result in zip(jobs, drawn, strict=True):
        assert result is not None
        data, job_notes = result
        notes += job_notes
        if data is not None:
            png[name] = data
            captions.append((name, caption))
    return png, captions, notes


def make_figures(doc: dict[str, Any], agents: dict[str, list[Any]], traces: dict,
                 pool: WorkerPool | None = None,
                 ) -> tuple[dict[str, bytes], list[tuple[str, str]], list[str]]:
    """The figures (:func:`collect_figures`), drawn on ``pool``'s workers
    (:mod:`hev_gym.experiments.processes`), or in this process."""
    jobs = figure_jobs(doc, agents, traces)
    order = drawing_order(jobs)
    drawn: list[tuple[bytes | None, list[str]] | None] = [None] * len(jobs)
    for i, result in (pool or WorkerPool(1)).unordered(draw_figure,
                                                        [jobs[k][2] for k in order]):
        drawn[order[i]] = result
    return collect_figures(jobs, drawn)


def figures_unavailable() -> str | None:
    """The report's note when it cannot draw figures (matplotlib missing), else None."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return ("Figures unavailable: matplotlib is not installed "
                "(pip install 'hev-gym[plot]'); every table above is complete.")
    return None


# ---------------------------------------------------------------------------- writing
def write_report(out: Path, doc: dict[str, Any], agents: dict[str, list[Any]],
                 traces: dict, pool: WorkerPool | None = None,
                 drawn: tuple[dict[str, bytes], list[tuple[str, str]], list[str]] | None = None,
                 ) -> list[Path]:
    """Write figures, ``results.csv``, ``report.md``, ``headline.md`` and ``report.html``
    into ``out`` (each atomically); returns their paths. ``results.json`` is the caller's.
    The figures are ``drawn`` (:func:`make_figures`' answer) when the caller drew them
    already, else drawn here, on ``pool``'s workers or in this process."""
    written: list[Path] = []
    figure_note = figures_unavailable()
    if figure_note is not None:
        png, figures, notes = {}, [], []
    else:
        png, figures, notes = (drawn if drawn is not None
                               else make_figures(doc, agents, traces, pool))
        if notes:
            figure_note = "; ".join(notes) + "."
    fig_dir = out / "figures"
    if png:
        fig_dir.mkdir(exist_ok=True)
    for name, data in png.items():
        _atomic_write(fig_dir / name, data)
        written.append(fig_dir / name)
    if fig_dir.is_dir():  # figures of an earlier run that this one did not draw
        for stale in fig_dir.glob("*.png"):
            if stale.name not in png:
                remove_output(stale)  # only a figure hev-gym drew; a user's file stays
    doc["figure_note"] = figure_note
    blocks, head = build_blocks(doc, agents, figures, figure_note)
    files = {
        "results.csv": results_csv(doc["rows"]),
        "report.md": to_markdown(blocks),
        "headline.md": to_markdown(head),
        "report.html": to_html(blocks, png, "hev-gym benchmark"),
    }
    for name, text in files.items():
        _atomic_write(out / name, text)
        written.append(out / name)
    return written
