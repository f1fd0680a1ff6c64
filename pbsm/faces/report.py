"""Tables of metrics for people: Markdown summaries of :func:`pbsm.scenarios.experiments.report` records."""

from __future__ import annotations

import math
import shlex

from pbsm.scenarios.experiments import run_label

__all__ = [
    "run_label",
    "format_value",
    "RESOLUTION",
    "format_metric",
    "tune_markdown",
    "metrics_line",
    "summary_markdown",
    "claims_markdown",
    "provenance_markdown",
]


def format_value(value) -> str:
    """A metric for a table: four significant digits, ``never`` for a time never reached, yes/no."""
    if value is None:
        return "never"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return f"{value:.4g}"


RESOLUTION = (
    ("_m_s2", 0.1),
    ("_rad_s", 0.01),
    ("_m_s", 0.01),
    ("_mm", 0.1),
    ("_deg", 0.01),
    ("_bar", 0.001),
    ("_fraction", 0.001),
    ("_s", 0.01),
)
"""The printed resolution of a metric by the unit its name ends with (the first suffix that matches):
coarse enough that a notebook's printed value does not change with the CPU or BLAS, fine enough for
the comparisons the notebooks make."""


def format_metric(key: str, value) -> str:
    """A metric for a notebook's output: rounded to the :data:`RESOLUTION` of its unit, ``< r`` below the
    resolution ``r`` (never rounding-level noise), ``never`` for a time never reached, yes/no."""
    if value is None:
        return "never"
    if isinstance(value, bool):
        return "yes" if value else "no"
    res = next((r for suffix, r in RESOLUTION if key.endswith(suffix)), None)
    if res is None:
        raise ValueError(f"metric {key!r} has no known unit suffix ({', '.join(s for s, _ in RESOLUTION)})")
    if abs(value) < res:
        return f"< {res:g}"
    decimals = max(0, -math.floor(math.log10(res)))
    return f"{value:.{decimals}f}"


def _table_value(key: str, value) -> str:
    """A value of a Markdown table by its name: a metric (a name with a unit suffix of :data:`RESOLUTION`) by
    :func:`format_metric`, to its unit's resolution; a count or a statistic (no unit) by :func:`format_value`."""
    if any(key.endswith(suffix) for suffix, _ in RESOLUTION):
        return format_metric(key, value)
    return format_value(value)


def metrics_line(rec: dict, keys=None) -> str:
    """``step / method1: overshoot_deg < 0.01, rise_time_s 1.04``: the ``keys`` (default all) of a record of
    :func:`pbsm.scenarios.experiments.report`, each by :func:`format_metric`."""
    m = rec["metrics"]
    keys = list(m) if keys is None else list(keys)
    missing = [k for k in keys if k not in m]
    if missing:
        raise ValueError(f"metric {missing[0]!r} is not in the record of {run_label(rec)}; it has {', '.join(m)}")
    return f"{run_label(rec)} / {rec['controller']}: " + ", ".join(f"{k} {format_metric(k, m[k])}" for k in keys)


def provenance_markdown(prov: dict, title: str = "How this was made") -> str:
    """A provenance record (:mod:`pbsm.scenarios.provenance`) as a Markdown section: the command, the
    versions, the parameter files with their SHA-256, the values set over them, the build."""
    cmd = prov.get("command")
    lines = [f"## {title}", ""]
    lines.append(f"- command: `{shlex.join(cmd)}`" if cmd else "- command: none (made in Python; see the record)")
    lines.append("- versions: " + ", ".join(f"{k} {prov[k]}" for k in ("pbsm", "casadi", "numpy", "python")))
    for name, sources in prov["parameters"].items():
        for src in sources:
            lines.append(
                f"- {name}: `{src['file']}` (sha256 `{src['sha256']}`)"
                if "file" in src
                else f"- {name}: `{src['set']}` (set by {src['by']})"
            )
    if prov["overrides"]:
        lines.append("- set: " + ", ".join(f"`{text}`" for text in prov["overrides"]))
    b = prov["build"]
    flags = " ".join(b["cflags"])
    compiler = f"{b['compiler']} ({b['compiler_version']})" if b["compiler"] else "no C compiler"
    lines.append(f"- build: {b['backend'] or 'compiled C where a compiler is found'}; {compiler}; flags `{flags}`")
    return "\n".join(lines) + "\n"


_EACH_RECORD = "Each record of `metrics.json` holds its own provenance, with the `pbsm run` command that remakes it."


def summary_markdown(
    records: list[dict], title: str = "Metrics of every experiment and controller", provenance: dict | None = None
) -> str:
    """One Markdown table per experiment, a column per controller, each metric to its unit's resolution
    (:func:`format_metric`); with ``provenance``, a section saying how it was made
    (:func:`provenance_markdown`)."""
    lines = [f"# {title}", ""]
    by_exp: dict = {}
    for rec in records:
        by_exp.setdefault(run_label(rec), []).append(rec)
    for label, recs in by_exp.items():
        lines += [f"## {label}", "", "| metric | " + " | ".join(r["controller"] for r in recs) + " |"]
        lines.append("| --- |" + " ---: |" * len(recs))
        for key in recs[0]["metrics"]:
            lines.append(f"| {key} | " + " | ".join(_table_value(key, r["metrics"][key]) for r in recs) + " |")
        lines.append("")
    if provenance is not None:
        lines += [provenance_markdown(provenance)]
        if any("provenance" in r for r in records):
            lines += [_EACH_RECORD, ""]
    return "\n".join(lines)


def claims_markdown(doc: dict, title: str = "The paper's claims on the nominal arm") -> str:
    """A Markdown table of :func:`pbsm.scenarios.claims.claims_json`'s document: claim, the paper's words, where,
    rule, the values read (by run, each metric to its unit's resolution), verdict (its state, and for a claim
    that does not hold which part fails or lies inside the margin), what changed from the previous rule and
    why; with an ensemble (:func:`pbsm.scenarios.ensembles.ensemble_claims`) also the arms in each state and
    the drivers."""
    ensemble = any("ensemble" in c for c in doc["claims"])
    head = "| claim | the paper | where | rule | values | verdict | changed |"
    lines = [
        f"# {title}",
        "",
        head + (" arms | drivers |" if ensemble else ""),
        "| --- " * (9 if ensemble else 7) + "|",
    ]
    for c in doc["claims"]:
        nominal = c["nominal"]
        state = nominal.get("state", "holds" if nominal["holds"] else "does not hold")
        runs: dict[str, list[str]] = {}  # the values a rule read, by the run they come from
        for key, value in nominal["values"].items():
            run, _, name = key.rpartition("/")
            runs.setdefault(run, []).append(f"{name} {_table_value(name, value)}")
        values = "<br>".join(f"{run}: {', '.join(items)}" if run else ", ".join(items) for run, items in runs.items())
        verdict = state if state == "holds" else f"**{state}**: {nominal['detail']}"
        changes = "<br>".join(
            f"{ch['old rule']} \u2192 {ch['new rule']} ({ch['why']}; before: {ch['old verdict']})"
            for ch in c.get("changes", [])
        )
        cells = [c["id"], f"\u201c{c['quote']}\u201d", c["where"], c["rule"], values, verdict, changes]
        if ensemble:
            e = c["ensemble"]
            arms = ", ".join(f"{s} {n}" for s, n in e["states"].items() if n) + f" of {e['n']}"
            if "pooled" in e:
                arms += f"; pooled ({e['pooled']['pairs']} paired draws): {e['pooled']['state']}"
            top = ", ".join(f"{d['parameter']} {d['index']:.2f}" for d in c["drivers"][:3] if d["above_noise"])
            cells += [arms, top or "none above noise"]
        lines.append("| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |")
    lines.append("")
    if doc.get("provenance") is not None:
        lines.append(provenance_markdown(doc["provenance"]))
    return "\n".join(lines)


def tune_markdown(doc: dict) -> str:
    """The report of ``pbsm tune`` as markdown: the tuned values beside the start's (Table I's), and both
    points' objective, violation and constraints on the nominal arm, the tuning arms and the held-out ones
    (``doc``: the ``--json`` document)."""
    head, best = doc["tuning"], doc["best"]
    lines = [
        f"# pbsm tune: {doc['controller']}",
        "",
        doc["what"],
        "",
        "| parameter | start | tuned |",
        "| --- | ---: | ---: |",
    ]
    for name, x0 in zip(head["names"], head["start"], strict=True):
        lines.append(f"| {name} | {x0:.4g} | {best['params'][name]:.4g} |")
    comparison = doc.get("comparison")
    if comparison:
        lines += [
            "",
            "| arms | point | objective (mm) | feasible | violation | broken constraints |",
            "| --- | --- | ---: | --- | ---: | --- |",
        ]
        for label, part in comparison.items():
            for which in ("start", "tuned"):
                rec = part[which]
                broken = ", ".join(f"{k} {g:+.2f}" for k, g in rec["constraints"].items() if g > 0) or "none"
                obj = "n/a" if rec["objective"] is None else f"{rec['objective']:.3g}"
                lines.append(
                    f"| {label} ({part['arms']}) | {which} | {obj} | {'yes' if rec['feasible'] else 'no'} | "
                    f"{rec['violation']:.3g} | {broken} |"
                )
    text = "\n".join(lines) + "\n"
    return text + "\n" + provenance_markdown(doc["provenance"]) if doc.get("provenance") else text
