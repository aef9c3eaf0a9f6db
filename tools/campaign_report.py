"""``uav-campaign report``: a campaign's results as a Markdown page and PNG plots (matplotlib, Agg).

What it shows: per controller the distributions of J̄₁, J̄₂ and the tracking error (box plots) and
a summary table; for each factor that varies, the learners' success rate (the game's learned policy
validated and in use at the end of the flight) and their P error against the GARE of the plant flown;
why learners refused their weights; and the worst flights, each with the command that flies it again.
"""

from __future__ import annotations

import math
import tomllib
from collections import Counter
from pathlib import Path

import numpy as np

from tools.campaign_spec import Campaign, parse_campaign
from tools.campaign_store import CampaignDir
from tools.flight_case import GAMES, LEARNING, learner_of

LABELS = {"J1": "J̄₁", "J2": "J̄₂", "rms_pos": "RMS position error [m]", "rms_pos_after_10s": "RMS position error after 10 s [m]",
          "max_pos": "max position error [m]", "max_pos_after_10s": "max position error after 10 s [m]",
          "rms_yaw": "RMS yaw error [rad]", "max_yaw": "max yaw error [rad]",
          "rms_yaw_after_10s": "RMS yaw error after 10 s [rad]", "duration": "duration [s]"}
BINS = 5  # a drawn factor's flights are split into this many equally full bins for the success rate


def _learning(name: str) -> bool:
    return learner_of(name)[0] in LEARNING


def _num(v: object) -> float:
    return float("nan") if v is None else float(v)


def _median_iqr(xs: list[float], spec: str) -> str:
    a = np.array([x for x in xs if x is not None and math.isfinite(x)])
    if not len(a):
        return "-"
    q1, q2, q3 = np.percentile(a, [25, 50, 75])
    return f"{q2:{spec}} [{q1:{spec}}–{q3:{spec}}]"


def _pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.0f} % ({k}/{n})" if n else "-"


def _tracking_metric(metrics: tuple[str, ...]) -> str | None:
    return next((m for m in ("rms_pos_after_10s", "rms_pos", "max_pos") if m in metrics), None)


def _box_figure(rows: list[dict], controllers: list[str], metrics: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.8), squeeze=False)
    for ax, m in zip(axes[0], metrics):
        data = [[r[m] for r in rows if r["controller"] == c and r[m] is not None and math.isfinite(r[m])]
                for c in controllers]
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(controllers) + 1), controllers, rotation=30, ha="right")
        ax.set_title(LABELS.get(m, m))
        if all(d for d in data) and min(min(d) for d in data) > 0 and max(max(d) for d in data) > 20 * min(min(d) for d in data):
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _levels(camp: Campaign, factor: str, rows: list[dict]) -> tuple[list[str], list[list[dict]]]:
    """The factor's levels (grid values, or equally full bins of the drawn values) and their flights."""
    if factor in camp.grid:
        vals = list(camp.grid[factor])
        return [str(v) for v in vals], [[r for r in rows if r[factor] == v] for v in vals]
    xs = np.array([r[factor] for r in rows])
    edges = np.quantile(xs, np.linspace(0, 1, BINS + 1)) if len(xs) else np.zeros(BINS + 1)
    groups = [[r for r in rows if (lo <= r[factor] < hi) or (i == BINS - 1 and r[factor] == hi)]
              for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:]))]
    return [f"{lo:.2f}–{hi:.2f}" for lo, hi in zip(edges[:-1], edges[1:])], groups


def _tracking_figure(camp: Campaign, factor: str, rows: list[dict], controllers: list[str], metric: str,
                     path: Path) -> list[str]:
    """Every controller's ``metric`` (median and interquartile range) against ``factor``; returns the
    Markdown table lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels, groups = _levels(camp, factor, rows)
    x = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    table = [f"| {factor} | " + " | ".join(controllers) + " |", "|---|" + "---|" * len(controllers)]
    cells = []
    for i, c in enumerate(controllers):
        q = []
        col = []
        for grp in groups:
            xs = [r[metric] for r in grp if r["controller"] == c and r[metric] is not None and math.isfinite(r[metric])]
            q.append(np.percentile(xs, [25, 50, 75]) if xs else np.full(3, np.nan))
            col.append(_median_iqr(xs, ".3g"))
        q = np.array(q)
        cells.append(col)
        ax.plot(x, q[:, 1], "-o", color=f"C{i}", label=c)
        ax.fill_between(x, q[:, 0], q[:, 2], color=f"C{i}", alpha=0.2)
    for j, lab in enumerate(labels):
        table.append(f"| {lab} | " + " | ".join(col[j] for col in cells) + " |")
    ax.set_xticks(x, labels, rotation=20)
    ax.set_xlabel(factor)
    ax.set_ylabel(LABELS.get(metric, metric) + "\nmedian, IQR shaded")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return table


def _factor_figure(camp: Campaign, factor: str, rows: list[dict], learners: list[str], path: Path) -> list[str]:
    """Success rate and P error against ``factor``; returns the Markdown table lines of the success rates."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels, groups = _levels(camp, factor, rows)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    x = np.arange(len(labels))
    table = [f"| {factor} | " + " | ".join(f"{c} {g[:3]}" for c in learners for g in GAMES) + " |",
             "|---|" + "---|" * (len(learners) * len(GAMES))]
    cells: dict[tuple[str, str], list[str]] = {}
    colours = {c: f"C{i}" for i, c in enumerate(learners)}
    points = 0  # a colour per controller, a line/marker per game
    for c in learners:
        for g, ls in zip(GAMES, ("-", "--")):
            rate, text = [], []
            for grp in groups:
                mine = [r for r in grp if r["controller"] == c]
                k = sum(r[f"{g}_status"] == "learned" for r in mine)
                rate.append(k / len(mine) if mine else float("nan"))
                text.append(_pct(k, len(mine)))
            cells[(c, g)] = text
            a1.plot(x, rate, ls, color=colours[c], marker="o" if g == "position" else "^", label=f"{c} {g}")
            mine = [r for r in rows if r["controller"] == c and r[f"{g}_status"] == "learned"]
            points += len(mine)
            if factor in camp.grid:
                xs = [labels.index(str(r[factor])) + (0.08 if g == "attitude" else -0.08) for r in mine]
            else:
                xs = [r[factor] for r in mine]
            a2.scatter(xs, [max(r[f"{g}_P_error"], 1e-9) for r in mine], s=10, color=colours[c],
                       marker="o" if g == "position" else "^", label=f"{c} {g}")
    for i, lab in enumerate(labels):
        table.append(f"| {lab} | " + " | ".join(cells[(c, g)][i] for c in learners for g in GAMES) + " |")
    a1.set_xticks(x, labels, rotation=20)
    a1.set_ylim(-0.05, 1.05)
    a1.set_ylabel("learned (fraction of flights)")
    a1.set_xlabel(factor)
    a1.grid(alpha=0.3)
    a1.legend(fontsize=7)
    if factor in camp.grid:
        a2.set_xticks(x, labels, rotation=20)
    a2.set_ylabel("learned P: error vs GARE of the plant flown")
    a2.set_xlabel(factor)
    a2.grid(alpha=0.3)
    if points:
        a2.set_yscale("log")
        a2.legend(fontsize=7)
    else:
        a2.text(0.5, 0.5, "no game learned", ha="center", va="center", transform=a2.transAxes)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return table


def write_report(store: CampaignDir, out: Path, worst: int = 10, campaign_dir: str | None = None) -> Path:
    """Write ``out/report.md`` and its PNGs for the campaign in ``store``; returns the Markdown file."""
    meta = store.meta()
    camp = parse_campaign(tomllib.loads(meta.campaign_toml), meta.campaign_file)
    planned = set(meta.flight_ids)
    rows = [r for r in store.read().to_pylist() if r["id"] in planned]
    ok = [r for r in rows if r["error"] is None]
    out.mkdir(parents=True, exist_ok=True)
    controllers = [c for c in camp.grid["controller"] if any(r["controller"] == c for r in ok)]
    learners = [c for c in controllers if _learning(c)]
    track = _tracking_metric(meta.metrics)
    shown = [m for m in ("J1", "J2") if m in meta.metrics] + ([track] if track else [])
    lines = [f"# Campaign {meta.name}", "",
             f"`{meta.campaign_file}`: {len(rows)} of {len(planned)} flights done "
             f"({len(rows) - len(ok)} failed), {meta.duration:g} s each; "
             f"{sum(_num(r['wall_s']) for r in rows) / 60:.1f} min of flying on "
             f"{len({r['worker'] for r in rows})} worker(s).", ""]
    varying = [f for f in camp.grid if len(camp.grid[f]) > 1 and f not in ("controller", "seed")] + sorted(camp.drawn)
    fixed = {f: v[0] for f, v in camp.grid.items() if len(v) == 1}
    lines += ["Factors: " + "; ".join([f"{f} {list(camp.grid[f])}" for f in camp.grid if len(camp.grid[f]) > 1]
                                      + [f"{f} {d.kind}({d.a:g}, {d.b:g})" for f, d in sorted(camp.drawn.items())])
              + (f"; fixed: {', '.join(f'{k} = {v}' for k, v in fixed.items())}" if fixed else "") + ".", ""]
    if not ok:
        lines.append("No flight has finished yet.")
        path = out / "report.md"
        path.write_text("\n".join(lines) + "\n")
        return path
    # ------------------------------------------------------------ per controller
    lines += ["## Per controller", "",
              "Median [interquartile range]; learned: the game's learned policy validated and in use at the end; "
              "P error (median over the flights in which the game learned): the learned P against the GARE of the "
              "plant flown / against the GARE of the nominal model the controller believes; the last column is how "
              "far the nominal GARE itself is from the flown one (median over the flights); policy flown vs "
              "behaviour: the worst-case cost (the flown plant's game, tr P_K) of the policy in use at the end over "
              "the behaviour policy's, the largest over the flights (above 1: a flight ended on a worse policy).", ""]
    head = ["controller", "flights", *(LABELS.get(m, m) for m in shown), "position learned", "attitude learned",
            "position P error, flown / nominal", "attitude P error, flown / nominal", "nominal vs flown P, pos / att",
            "policy flown vs behaviour, largest pos / att"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in controllers:
        mine = [r for r in ok if r["controller"] == c]
        cells = [c, str(len(mine)), *(_median_iqr([r[m] for r in mine], ".4g") for m in shown)]
        for g in GAMES:
            cells.append(_pct(sum(r[f"{g}_status"] == "learned" for r in mine), len(mine)) if _learning(c) else "-")
        for g in GAMES:
            done = [r for r in mine if r[f"{g}_status"] == "learned"]
            cells.append(f"{np.median([r[f'{g}_P_error'] for r in done]):.2%} / "
                         f"{np.median([r[f'{g}_P_error_vs_nominal'] for r in done]):.3%}" if done else "-")
        model = [[r[f"{g}_nominal_vs_flown_P"] for r in mine if r[f"{g}_nominal_vs_flown_P"] is not None] for g in GAMES]
        cells.append(" / ".join(f"{np.median(x):.1%}" for x in model) if all(model) else "-")
        value = [[r[f"{g}_value_vs_behaviour"] for r in mine if r.get(f"{g}_value_vs_behaviour") is not None]
                 for g in GAMES]  # (a store written before the column: none)
        cells.append(" / ".join(f"{max(x):.4g}" for x in value) if _learning(c) and all(value) else "-")
        lines.append("| " + " | ".join(cells) + " |")
    _box_figure(ok, controllers, shown, out / "distributions.png")
    lines += ["", "![distributions per controller](distributions.png)", ""]
    # ------------------------------------------------------------ against each factor
    if track and varying:
        lines += [f"## Tracking against each factor ({LABELS.get(track, track)})", "",
                  "Median [interquartile range] over the flights at each level (a drawn factor: equally full bins).", ""]
        for f in varying:
            png = f"tracking_{f}.png"
            table = _tracking_figure(camp, f, ok, controllers, track, out / png)
            lines += [f"### {f}", "", *table, "", f"![{LABELS.get(track, track)} against {f}]({png})", ""]
    if learners and varying:
        lines += ["## The learners against each factor", ""]
        for f in varying:
            png = f"factor_{f}.png"
            table = _factor_figure(camp, f, [r for r in ok if r["controller"] in learners], learners, out / png)
            lines += [f"### {f}", "", "Learned (share of flights):", "", *table, "", f"![learners against {f}]({png})", ""]
    reasons = Counter((r["controller"], g, r[f"{g}_status"], r[f"{g}_reason"] or "-")
                      for r in ok if _learning(r["controller"]) for g in GAMES if r[f"{g}_status"] != "learned")
    if reasons:
        lines += ["## Not learned, and why", "", "| controller | game | status at the end | refusal reasons | flights |",
                  "|---|---|---|---|---|"]
        for (c, g, st, why), n in sorted(reasons.items(), key=lambda kv: (-kv[1], kv[0])):
            lines.append(f"| {c} | {g} | {st} | {why} | {n} |")
        lines.append("")
    # ------------------------------------------------------------ the worst flights
    key = next((m for m in ("J1", *meta.metrics) if m in meta.metrics), None)
    where = campaign_dir or str(store.root)
    lines += [f"## The {min(worst, len(ok))} worst flights (by {LABELS.get(key, key)})", "",
              f"Each flies again, alone, with the command beside it (from the directory the campaign was run in; "
              f"it prints the row as JSON and writes it under `{where}/refly-ID`).", ""]
    lines += ["| id | controller | factors | seed | " + " | ".join(LABELS.get(m, m) for m in shown) + " | command |",
              "|---|---|---|---|" + "---|" * len(shown) + "---|"]
    for r in sorted(ok, key=lambda r: -_num(r[key]) if math.isfinite(_num(r[key])) else -math.inf)[:worst]:
        fac = ", ".join(f"{f} {r[f]:.3f}" if isinstance(r[f], float) else f"{f} {r[f]}" for f in varying)
        cmd = f"uav-campaign run {meta.campaign_file} --only {r['id']} --out {where}/refly-{r['id']}"
        lines.append(f"| {r['id']} | {r['controller']} | {fac or '-'} | {r['seed']} | "
                     + " | ".join(f"{_num(r[m]):.4g}" for m in shown) + f" | `{cmd}` |")
    failed = [r for r in rows if r["error"] is not None]
    if failed:
        lines += ["", "## Failed flights", "", "| id | controller | seed | error |", "|---|---|---|---|"]
        lines += [f"| {r['id']} | {r['controller']} | {r['seed']} | {r['error']} |" for r in failed[:50]]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
