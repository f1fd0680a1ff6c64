"""Tables of metrics for people: Markdown summaries of :func:`pbsm.experiments.report` records."""

from __future__ import annotations

__all__ = ["run_label", "format_value", "summary_markdown"]


def run_label(rec: dict) -> str:
    """``circle (10 s)``, ``step``, ``fault (restart)``: the experiment of a record, with its period or fault."""
    if rec.get("period_s") is not None:
        return f"{rec['experiment']} ({rec['period_s']:g} s)"
    if rec.get("fault") is not None:
        return f"{rec['experiment']} ({rec['fault']})"
    return rec["experiment"]


def format_value(value) -> str:
    """A metric for a table: four significant digits, ``never`` for a time never reached, yes/no."""
    if value is None:
        return "never"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return f"{value:.4g}"


def summary_markdown(records: list[dict], title: str = "Metrics of every experiment and controller") -> str:
    """One Markdown table per experiment, a column per controller."""
    lines = [f"# {title}", ""]
    by_exp: dict = {}
    for rec in records:
        by_exp.setdefault(run_label(rec), []).append(rec)
    for label, recs in by_exp.items():
        lines += [f"## {label}", "", "| metric | " + " | ".join(r["controller"] for r in recs) + " |"]
        lines.append("| --- |" + " ---: |" * len(recs))
        for key in recs[0]["metrics"]:
            lines.append(f"| {key} | " + " | ".join(format_value(r["metrics"][key]) for r in recs) + " |")
        lines.append("")
    return "\n".join(lines)
