"""The report's first section, "What this shows": per stage one or two sentences with its key
numbers, and flags for what looks wrong.

Everything comes from the numbers the section describers already read (``Section.data`` and
``Section.facts``); nothing is recomputed here. Flags (shown as warning boxes):

* a predictor's test R² below `LOW_R2` (the forest explains little of the quality there);
* no voxel of the map above p̂ (every thresholded metric then sees an empty map);
* Sinkhorn solves stopped at their cap (POT's 1000 iterations, or the converged solver's
  safety cap under ``--wd-solver converged``: named as what the run used);
* metric folders whose U_occ cuboid sets differ (their medians are not comparable);
* failed demo steps, a random NBV choice, indicators that separate nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mapqual_cli.report.model import RunReport, Section, as_dict, fmt_value

LOW_R2 = 0.3
STAT_LABELS = {"n_omega": "n_Ω", "sigma_theta": "σ_θ"}
SET_LABELS = {"occ": "U_occ", "empty": "U_empty"}
MAX_ITEMS = 6  # groups of a predictor, metric sections compared, ...


@dataclass
class Finding:
    stage: str
    anchor: str  # the id of the section it summarises
    sentences: list[str] = field(default_factory=list)
    flags: list[str] = field(default_factory=list)


def _g(v, spec: str = ".3g") -> str:
    """A number for a sentence: 3 significant digits, large ones in full (11,000, not 1.1e+04)."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return "?"
    if spec == ".3g" and 1000 <= abs(x) < 1e15:
        return f"{x:,.0f}"
    return format(x, spec)


def _facts(s: Section) -> dict[str, str]:
    return dict(s.facts)


def _metric_unit(name: str) -> str:
    from mapqual_cli.report.results import metric_unit

    return metric_unit(name)


def _world(s: Section, f: Finding) -> None:
    w = s.data.get("world") or {}
    if not w:
        return
    asset = str(w.get("asset", "assets"))
    if w.get("count") == 1 and asset.endswith("s"):
        asset = asset[:-1]
    what = f"{w.get('count', '?')} {asset}"
    if w.get("distribution"):
        what += f" ({w['distribution']} placement)"
    size = f" in a {_g(w['size'], 'g')} × {_g(w['size'], 'g')} m world" if w.get("size") else ""
    seed = f", seed {w['seed']}" if "seed" in w else ""
    f.sentences.append(f"{what}{size}{seed}.")


def _recording(s: Section, f: Finding) -> None:
    facts = _facts(s)
    parts = [f"{facts[k]} {k}" for k in ("scans", "points") if k in facts]
    if "duration" in facts:
        parts.append(f"{facts['duration']} long")
    if parts:
        f.sentences.append(", ".join(parts) + ".")


def _explore(s: Section, f: Finding) -> None:
    d = s.data.get("explore") or {}
    if not d:
        return
    prov = as_dict(d.get("provenance"))
    params = as_dict(prov.get("parameters"))
    policy = as_dict(params.get("explore")).get("policy")
    n = d.get("goals", "?")
    text = f"{n} goal{'' if n == 1 else 's'}" + (f" ({policy} policy)" if policy else "")
    if "final_discovered" in d:
        text += f", {_g(100 * float(d['final_discovered']), '.1f')} % of the ground plane discovered"
    if "final_Q" in d:
        text += f", final map quality Q = {_g(d['final_Q'])}"
        q = as_dict(d.get("quality"))
        if "Q_occ" in q and "Q_empty" in q:  # eq. 6.5 against the world's reference grid
            norm = as_dict(params.get("explore")).get("q_norm")
            text += f" (Q_occ {_g(q['Q_occ'])}, Q_empty {_g(q['Q_empty'])}; eq. 6.5" + (
                f", {norm} bounds)" if norm else ")"
            )
    if "path_length" in d:
        text += f", path {_g(d['path_length'], '.1f')} m"
    f.sentences.append(text + (f" (stopped: {d['stop_reason']})." if d.get("stop_reason") else "."))


def _grid(s: Section, f: Finding) -> None:
    g = s.data.get("grid") or {}
    if not g:
        return
    shape = " × ".join(map(str, g["shape"]))
    ext = g.get("extent")
    size = f" ({' × '.join(_g(x, '.1f') for x in ext)} m)" if ext else ""
    text = f"{shape} voxels of {_g(g['res'], 'g')} m{size}; "
    if s.kind == "map":
        share = 100.0 * g["known"] / g["voxels"] if g["voxels"] else 0.0
        text += f"{g['known']:,} known ({_g(share, '.1f')} % of the box), {g['occupied']:,} occupied."
    else:
        text += f"{g['occupied']:,} occupied."
    f.sentences.append(text)
    if s.kind == "map" and g["voxels"] and g["known"] == 0:
        f.flags.append(f"{g['name']}: no voxel is known: the map is empty")


def _metrics(s: Section, f: Finding) -> None:
    d = s.data.get("metrics") or {}
    if not d:
        return
    counts = d.get("counts", {})
    med = d.get("medians", {})
    occ = [f"{k} {_g(v['median'])}{_metric_unit(k)}" for k, v in med.items() if v["set"] == "U_occ"]
    empty = [f"{k} {_g(v['median'])}{_metric_unit(k)}" for k, v in med.items() if v["set"] == "U_empty"]
    n_occ = next((v["n"] for v in med.values() if v["set"] == "U_occ"), None)
    n_empty = next((v["n"] for v in med.values() if v["set"] == "U_empty"), None)
    what = (
        f"{d['map']} against the reference {d['reference']}"
        if d.get("map") and d.get("reference")
        else s.where
    )
    edge = f" of {_g(d['cuboid'], 'g')} m" if d.get("cuboid") else ""
    text = f"{what}, over {counts.get('cuboids', 0):,} cuboids{edge}"
    if occ:
        text += f". Medians over the {n_occ:,} observed U_occ cuboids: " + ", ".join(occ)
    if empty:
        text += f"; over the {n_empty:,} observed U_empty cuboids: " + ", ".join(empty)
    f.sentences.append(text + ".")
    for c in d.get("occ_check", []):
        if c.get("voxels_above") == 0:
            f.flags.append(
                f"no voxel of the map is above p̂ = {_g(c.get('occ_threshold'), 'g')} (highest occupancy "
                f"probability {_g(c.get('max_probability'))}): every metric thresholded at p̂ sees an "
                "empty map; lower --occ-threshold or record more scans per stop"
            )
    n = counts.get("U_occ") if n_occ is None else n_occ
    for col, v in (d.get("capped") or {}).items():
        if not v:
            continue
        if d.get("solver") == "converged":
            f.flags.append(
                f"{col}: {v:,} of {n:,} observed U_occ Sinkhorn solves reached the converged solver's "
                "safety cap (unconverged values)"
            )
        else:
            f.flags.append(
                f"{col}: {v:,} of {n:,} observed U_occ Sinkhorn solves stopped unconverged at POT's "
                "1000-iteration cap (as ot.sinkhorn2); --wd-solver converged solves them to the tolerance"
            )


def _stats(s: Section, f: Finding) -> None:
    d = s.data.get("stats") or {}
    if not d:
        return
    edge = f" of {_g(d['cuboid'], 'g')} m" if d.get("cuboid") else ""
    scans = f"{d['scans']} scans; " if d.get("scans") is not None else ""
    f.sentences.append(f"{scans}{d['observed']:,} of {d['cells']:,} cells{edge} observed.")
    if d["cells"] and d["observed"] == 0:
        f.flags.append(f"{s.where}: no cell was observed")


def _indicators(s: Section, f: Finding) -> None:
    d = s.data.get("indicators") or {}
    ratios = d.get("ratios") or {}
    if not ratios:
        return
    alpha = f"α = {_g(d['alpha'], 'g')}" if d.get("alpha") is not None else "α"
    n = d.get("experiments") or 0
    text = f"one-sided Mann–Whitney U, {alpha}, {n} experiment{'s' if n != 1 else ''}"
    parts = []
    for st in ("occ", "empty"):
        always, some, never, undefined = [], [], [], []
        for stat, row in ratios.items():
            c = row.get(st) if isinstance(row, dict) else None
            if not isinstance(c, dict):
                continue
            r = c.get("ratio")
            label = STAT_LABELS.get(stat, stat)
            if not isinstance(r, (int, float)) or r != r:
                undefined.append(label)
            elif r >= 1.0:
                always.append(label)
            elif r > 0:
                some.append(f"{label} ({_g(r, '.2f')})")
            else:
                never.append(label)
        if not (always or some or never or undefined):
            continue
        metric = d.get("occ_metric" if st == "occ" else "empty_metric")
        bits = []
        if always:
            bits.append("significant in every experiment: " + ", ".join(always))
        if some:
            bits.append("in some: " + ", ".join(some))
        if never:
            bits.append("in none: " + ", ".join(never))
        if undefined:
            bits.append("undefined: " + ", ".join(undefined))
        parts.append(f"on {SET_LABELS[st]}{f' ({metric})' if metric else ''} " + "; ".join(bits))
        if not always and not some and (never or undefined):
            f.flags.append(f"no statistic separates good from bad quality on {SET_LABELS[st]}")
    if parts:
        f.sentences.append(text + ": " + "; ".join(parts) + ".")


def _predictor(s: Section, f: Finding) -> None:
    d = s.data.get("predictor") or {}
    reports = d.get("reports") or []
    if not reports:
        return
    split = d.get("split") or "random"
    held = f", {_g(100 * float(d['test_size']), '.0f')} % held out" if d.get("test_size") else ""
    rep = f", {d['repeats']} repeats" if d.get("repeats") else ""
    items = []
    for r in reports[:MAX_ITEMS]:
        group = f" [{r.get('group')}]" if r.get("group") not in (None, "", "all") else ""
        items.append(
            f"{r.get('target', '?')} on {SET_LABELS.get(str(r.get('set')), r.get('set'))}{group} "
            f"{_g(r.get('r2_test'), '.2f')} (train {_g(r.get('r2_train'), '.2f')}, "
            f"{fmt_value(r.get('n_test'))} test cuboids)"
        )
    more = f", and {len(reports) - MAX_ITEMS} more" if len(reports) > MAX_ITEMS else ""
    f.sentences.append(
        f"random forests, {split} split{held}{rep}. R² on the test split: " + "; ".join(items) + more + "."
    )
    for r in reports:
        v = r.get("r2_test")
        if isinstance(v, (int, float)) and v < LOW_R2:
            group = f", group {r.get('group')}" if r.get("group") not in (None, "", "all") else ""
            f.flags.append(
                f"low test R² {_g(v, '.2f')} for {r.get('target', '?')} on "
                f"{SET_LABELS.get(str(r.get('set')), r.get('set'))}{group} (below {LOW_R2}): the forest "
                "explains little of the quality there; its predictions are not to be relied on"
            )


def _prediction(s: Section, f: Finding) -> None:
    d = s.data.get("prediction") or {}
    med = d.get("medians") or {}
    if not med:
        return
    items = [
        f"{k} {_g(v['median'])}{v.get('unit', '')} on {'occupied' if v['set'] == 'occ' else 'empty'} cells"
        for k, v in med.items()
    ]
    f.sentences.append(f"{fmt_value(d.get('cells'))} cells; median " + ", ".join(items) + ".")


def _nbv(s: Section, f: Finding) -> None:
    d = s.data.get("nbv") or {}
    goals = d.get("goals") or []
    if not goals:
        return
    g = goals[0]
    policy = f"{d['policy']} policy: " if d.get("policy") else ""
    many = f"{len(goals)} goals planned; the first: " if len(goals) > 1 else ""
    text = (
        f"{policy}{many}go to ({_g(g.get('x'), '.2f')}, {_g(g.get('y'), '.2f')}) m, "
        f"yaw {_g(g.get('yaw'), '.2f')} rad, utility {_g(g.get('utility'))} (gain {_g(g.get('gain'))}, "
        f"cost {_g(g.get('cost'))})"
    )
    if g.get("n_candidates") is not None:
        text += f", chosen from {fmt_value(g['n_candidates'])} candidates"
    if g.get("reason"):
        text += f" ({g['reason']})"
    f.sentences.append(text + ".")
    if g.get("random_choice") is True:
        f.flags.append("the goal was chosen at random (no candidate promised any gain)")


def _demo(s: Section, f: Finding, report: RunReport) -> None:
    steps = report.steps
    if not steps:
        return
    done = sum(st.status == "done" for st in steps)
    total = _facts(s).get("total time")
    f.sentences.append(f"{done} of {len(steps)} steps done" + (f" in {total}" if total else "") + ".")
    for st in steps:
        if st.status == "failed":
            f.flags.append(f"step {st.title or st.name} failed: {st.note or 'see its output'}")


def _study(s: Section, f: Finding) -> None:
    facts = [(k, v) for k, v in s.facts][:5]
    if facts:
        f.sentences.append(", ".join(f"{k} {v}" for k, v in facts) + ".")


def _degrade(s: Section, f: Finding) -> None:
    d = s.data.get("study") or {}
    cub = as_dict(d.get("cuboids"))
    sampled = as_dict(cub.get("sampled"))
    if not sampled:
        _study(s, f)
        return
    per = ", ".join(f"{w}: {n}" for w, n in list(sampled.items())[:MAX_ITEMS])
    n = f", cuboids of {cub['n']}³ voxels" if cub.get("n") else ""
    text = f"{sum(sampled.values()):,} U_occ cuboids sampled over {len(sampled)} world(s) ({per}){n}"
    agree = d.get("thesis_table_4_5_agreement")
    if isinstance(agree, dict) and agree.get("cells"):
        text += (
            f"; the sensitivity table agrees with the thesis's Table 4.5 in {agree.get('equal', '?')} of "
            f"{agree['cells']} cells"
        )
        diff = as_dict(agree.get("differences"))
        if diff:
            shown = [f"{k} {v.get('mapqual')} (thesis {v.get('thesis')})" for k, v in list(diff.items())[:4]]
            text += " (" + ", ".join(shown) + (", …" if len(diff) > 4 else "") + ")"
    f.sentences.append(text + ".")
    if sum(sampled.values()) < 10:
        f.flags.append(
            f"only {sum(sampled.values())} cuboids sampled: the sensitivity symbols rest on very few "
            "curves (raise --samples)"
        )


def _policies(s: Section, f: Finding) -> None:
    d = s.data.get("study") or {}
    table = [r for r in d.get("table") or [] if isinstance(r, dict)]
    rows = [r for r in table if r.get("type") == "all"] or table
    rows = [r for r in rows if isinstance(r.get("auc"), (int, float))]
    if not rows:
        _study(s, f)
        return
    best = max(rows, key=lambda r: r["auc"])
    items = ", ".join(f"{r.get('policy', '?')} {_g(r['auc'])}" for r in rows[:MAX_ITEMS])
    text = f"area under Q against discovered space (all world types): {items}; best: {best.get('policy')}"
    runs = d.get("runs")
    if runs:
        text += f" ({runs} run{'s' if runs != 1 else ''})"
    if d.get("best_alpha") is not None:
        text += f"; best α = {_g(d['best_alpha'], 'g')} (default {_g(d.get('default_alpha'), 'g')})"
    f.sentences.append(text + ".")


HANDLERS = {
    "world": _world,
    "recording": _recording,
    "explore": _explore,
    "map": _grid,
    "reference": _grid,
    "metrics": _metrics,
    "stats": _stats,
    "indicators": _indicators,
    "predictor": _predictor,
    "prediction": _prediction,
    "nbv": _nbv,
    "degrade": _degrade,
    "policies": _policies,
    "study": _study,
}


def _compare_cuboid_sets(report: RunReport) -> list[str]:
    """Flags for metric folders whose U_occ cuboid sets differ from the first one's."""
    found = [(s, s.data["metrics"]) for s in report.sections if (s.data.get("metrics") or {}).get("keys")]
    out: list[str] = []
    if len(found) < 2:
        return out
    base_s, base = found[0]
    for s, d in found[1 : MAX_ITEMS + 1]:
        if d.get("cuboid") != base.get("cuboid") and d.get("cuboid") and base.get("cuboid"):
            out.append(
                f"{base_s.where} and {s.where} use different cuboid edges ({_g(base['cuboid'], 'g')} m, "
                f"{_g(d['cuboid'], 'g')} m): their cuboids are not the same regions"
            )
            continue
        for key, label in (("occ", "U_occ"), ("observed_occ", "observed U_occ")):
            a, b = base["keys"][key], d["keys"][key]
            if a != b:
                out.append(
                    f"{base_s.where} and {s.where} evaluate different {label} cuboid sets ({len(a):,} and "
                    f"{len(b):,} cuboids, {len(a & b):,} in common): their medians are not comparable; "
                    "compare them on the common cuboids (same reference, --cuboid and crop)"
                )
                break
    return out


def findings(report: RunReport) -> list[Finding]:
    """One finding per section that has something to say, in the report's order."""
    out = []
    for i, s in enumerate(report.sections):
        f = Finding(s.title or s.kind, f"s{i}")
        try:
            if s.kind == "demo":
                _demo(s, f, report)
            elif s.kind in HANDLERS:
                HANDLERS[s.kind](s, f)
        except (KeyError, TypeError, ValueError, ZeroDivisionError) as err:  # odd data: say so, go on
            f.sentences.append(f"(could not summarise {s.where}: {err})")
        for w in s.data.get("warnings", []):  # the command's own warnings (summary.json), unless said already
            if not any(w.split(":")[0] == fl.split(":")[0] for fl in f.flags):
                f.flags.append(w)
        if f.sentences or f.flags:
            out.append(f)
    cross = _compare_cuboid_sets(report)
    if cross:
        out.append(Finding("Map quality across maps", "", [], cross))
    return out
