"""Evaluation reports: the paper-shaped tables (markdown and CSV), results.json and the plots.

:func:`write_report` writes, into a folder::

    metrics.md        per-object table (the paper's Tables 1 and 3 columns) + the self-validation
    metrics.csv       the same numbers, one row per object and a "mean" row
    results.json      Evaluation.to_dict(): settings, per-object metrics, mean, self-validation,
                      and every ground-truth instance's errors
    accuracy_curve.png   ADD(-S) accuracy against the threshold (0 to auc_max mm), per object
    residual_hist.png    mean rotation error per band of standardised reconstruction residual

Percentages in the tables are recalls x 100, as the paper prints them.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Mapping

import numpy as np

from pymeshpose.eval.evaluate import Evaluation, accuracy_curve
from pymeshpose.eval.viz import plot_bars, plot_curves, save_png

__all__ = [
    "GDRNET_PBR_ADDS",
    "GDRNET_PBR_PROJ2D",
    "LMO_NAMES",
    "LMO_REFERENCES",
    "PAPER_OCCLUSION_PROJ2D",
    "detection_table",
    "metrics_table",
    "write_report",
]

#: Object names of LINEMOD / LM-O by BOP obj_id.
LMO_NAMES = {
    1: "ape",
    2: "benchvise",
    4: "camera",
    5: "can",
    6: "cat",
    8: "driller",
    9: "duck",
    10: "eggbox",
    11: "glue",
    12: "holepuncher",
    13: "iron",
    14: "lamp",
    15: "phone",
}
#: The paper's Table 3: 2D projection accuracy (%) on OCCLUSION (LM-O), by BOP obj_id.
PAPER_OCCLUSION_PROJ2D = {1: 42.50, 5: 30.72, 6: 22.32, 8: 44.89, 9: 16.80, 10: 15.57, 11: 4.28, 12: 57.5}
#: GDR-Net (Wang et al., CVPR 2021) trained on BOP's PBR renders only, LM-O, by BOP obj_id (%): its
#: authors' per-object models, ImageNet-pretrained backbone, YOLOv4 boxes. 2D projection < 5 px and
#: ADD(-S) < 10% of the diameter: the synthetic-only state of the art to compare with.
GDRNET_PBR_PROJ2D = {1: 72.4, 5: 93.8, 6: 80.4, 8: 79.6, 9: 81.3, 10: 43.5, 11: 49.2, 12: 84.2}
GDRNET_PBR_ADDS = {1: 41.5, 5: 88.7, 6: 46.7, 8: 88.9, 9: 12.2, 10: 38.6, 11: 67.3, 12: 27.2}
#: The reference columns of an LM-O evaluation's table: {header: {obj_id: %}}.
LMO_REFERENCES = {
    "GDR-Net PBR 2D proj [%]": GDRNET_PBR_PROJ2D,
    "GDR-Net PBR ADD(-S) [%]": GDRNET_PBR_ADDS,
}

_COLUMNS = (  # (key, header, format)
    ("count", "N", "{:d}"),
    ("found", "found", "{:d}"),
    ("add_recall", "ADD(-S) <10% d [%]", "pct"),
    ("proj_recall", "2D proj <5 px [%]", "pct"),
    ("auc", "AUC ADD(-S) <100 mm [%]", "pct"),
    ("mean_rot_deg", "rot err [deg]", "{:.2f}"),
    ("median_rot_deg", "median rot err [deg]", "{:.2f}"),
    ("mean_trans_mm", "trans err [mm]", "{:.1f}"),
)


def _cell(value, fmt: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if fmt == "pct":
        return f"{100.0 * value:.2f}"
    return fmt.format(int(value) if fmt == "{:d}" else value)


def _headers(evaluation: Evaluation) -> list[str]:
    s = evaluation.settings
    out = []
    for key, header, _ in _COLUMNS:
        if key == "add_recall":
            header = f"ADD(-S) <{100 * s['add_threshold']:g}% d [%]"
        elif key == "proj_recall":
            header = f"2D proj <{s['proj_threshold']:g} px [%]"
        elif key == "auc":
            header = f"AUC ADD(-S) <{s['auc_max']:g} mm [%]"
        out.append(header)
    return out


def _name(m: Mapping) -> str:
    name = m.get("name") or f"obj {m['obj_id']}"
    return name + ("*" if m.get("symmetric") else "")


def metrics_table(
    evaluation: Evaluation,
    paper: Mapping[int, float] | None = None,
    paper_label: str = "paper 2D proj [%]",
    references: Mapping[str, Mapping[int, float]] | None = None,
) -> str:
    """The per-object table in markdown (symmetric objects marked *, as in the paper).

    Args:
        evaluation: from :func:`pymeshpose.eval.evaluate_poses`.
        paper: optional {obj_id: value} printed in an extra column (e.g. :data:`PAPER_OCCLUSION_PROJ2D`).
        paper_label: that column's header.
        references: more such columns, {header: {obj_id: value}} (e.g. :data:`LMO_REFERENCES`).
    """
    extra = ([(paper_label, paper)] if paper else []) + list((references or {}).items())
    headers = ["object"] + _headers(evaluation) + [label for label, _ in extra]
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(["---"] + ["---:"] * (len(headers) - 1)) + "|"]
    for obj_id, m in evaluation.per_object.items():
        cells = [_name(m)] + [_cell(m[k], f) for k, _, f in _COLUMNS]
        cells += [f"{ref[obj_id]:.2f}" if obj_id in ref else "-" for _, ref in extra]
        lines.append("| " + " | ".join(cells) + " |")
    if len(evaluation.per_object) > 1:
        mean = evaluation.mean
        cells = ["**mean**"] + [_cell(mean.get(k), f) for k, _, f in _COLUMNS]
        for _, ref in extra:
            vals = [ref[o] for o in evaluation.per_object if o in ref]
            cells.append(f"{np.mean(vals):.2f}" if vals else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _self_validation_text(evaluation: Evaluation) -> str:
    sv = evaluation.self_validation

    def num(x, fmt="{:.3f}"):
        return "-" if x is None or not math.isfinite(x) else fmt.format(x)

    lines = [
        "Self-validation (score = exp(-residual / (alpha * diameter)), see pymeshpose.inference):",
        "",
        f"- Spearman correlation, score vs rotation error: {num(sv['spearman_score_rot'])} "
        "(negative: a higher score goes with a smaller error)",
        f"- Spearman correlation, reconstruction residual vs rotation error: {num(sv['spearman_residual_rot'])}",
        "",
        "| standardised residual z | N | mean rot err [deg] | mean ADD(-S) / d | ADD(-S) recall [%] |",
        "|---|---:|---:|---:|---:|",
    ]
    for b in sv["bands"]:
        lines.append(
            f"| [{_band(b['low'])}, {_band(b['high'])}) | {b['count']} | {num(b['mean_rot_deg'], '{:.2f}')} | "
            f"{num(b['mean_add_rel'])} | {num(100 * b['add_recall'] if b['count'] else math.nan, '{:.1f}')} |"
        )
    return "\n".join(lines) + "\n"


def _band(x: float) -> str:
    return "-inf" if x == -math.inf else "inf" if x == math.inf else f"{x:g}"


def _csv(evaluation: Evaluation) -> str:
    buf = io.StringIO()
    keys = [k for k, _, _ in _COLUMNS]
    extra = ["mean_add_mm", "mean_proj_px"]
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["obj_id", "name", "symmetric", "diameter_mm"] + keys + extra)
    for obj_id, m in evaluation.per_object.items():
        w.writerow(
            [obj_id, m["name"], int(m["symmetric"]), f"{m['diameter']:.3f}"] + [_num(m[k]) for k in keys + extra]
        )
    mean = evaluation.mean
    w.writerow(["mean", "", "", ""] + [_num(mean.get(k)) for k in keys + extra])
    return buf.getvalue()


def _num(x) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return ""
    return str(int(x)) if isinstance(x, (int, np.integer)) else f"{float(x):.6g}"


def accuracy_curve_image(evaluation: Evaluation, steps: int = 201):
    """The ADD(-S) accuracy-threshold curve (%, 0 to auc_max mm), one curve per object."""
    xmax = evaluation.settings["auc_max"]
    x = np.linspace(0.0, xmax, steps)
    curves = {}
    for obj_id, m in evaluation.per_object.items():
        errs = [r["add_mm"] for r in evaluation.instances if r["obj_id"] == obj_id]
        curves[f"{_name(m)} (AUC {100 * m['auc']:.1f})"] = (x, 100.0 * accuracy_curve(errs, x))
    return plot_curves(
        curves, "ADD(-S) threshold [mm]", "accuracy [%]", "Accuracy-threshold curve", ylim=(0, 100), legend_lower=True
    )


def residual_histogram_image(evaluation: Evaluation):
    """Mean rotation error per band of standardised reconstruction residual (the paper's Fig. 6)."""
    bands = evaluation.self_validation["bands"]
    labels = [f"[{_band(b['low'])},{_band(b['high'])})" for b in bands]
    values = [b["mean_rot_deg"] for b in bands]
    notes = [f"n={b['count']}" for b in bands]
    return plot_bars(
        labels,
        values,
        "standardised reconstruction residual z (std. dev.)",
        "mean rot err [deg]",
        "Pose error vs reconstruction residual",
        annotations=notes,
    )


def write_report(
    evaluation: Evaluation,
    folder,
    title: str = "Evaluation",
    paper: Mapping[int, float] | None = None,
    notes: str = "",
    references: Mapping[str, Mapping[int, float]] | None = None,
) -> dict[str, Path]:
    """Writes metrics.md, metrics.csv, results.json and the two plots into ``folder`` (module docstring).

    Args:
        evaluation: from :func:`pymeshpose.eval.evaluate_poses`.
        folder: output folder (created).
        title: heading of metrics.md.
        paper: optional {obj_id: paper value} column (e.g. :data:`PAPER_OCCLUSION_PROJ2D`).
        notes: markdown paragraph placed under the title (what was evaluated, how).
        references: more reference columns, as :func:`metrics_table` takes them.

    Returns:
        {"markdown", "csv", "json", "curve", "histogram"}: the files written.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    s = evaluation.settings
    md = [f"# {title}", ""]
    if notes:
        md += [notes.strip(), ""]
    md += [
        metrics_table(evaluation, paper, references=references),
        "",
        f"{evaluation.mean['count']} ground-truth instances, {evaluation.mean['found']} with a prediction, "
        f"{evaluation.false_positives} unmatched predictions. Thresholds: ADD(-S) < {s['add_threshold']:g} x diameter "
        f"(ADI for objects marked *), 2D projection < {s['proj_threshold']:g} px, AUC up to {s['auc_max']:g} mm.",
        "",
        _self_validation_text(evaluation),
    ]
    paths = {
        "markdown": folder / "metrics.md",
        "csv": folder / "metrics.csv",
        "json": folder / "results.json",
        "curve": folder / "accuracy_curve.png",
        "histogram": folder / "residual_hist.png",
    }
    paths["markdown"].write_text("\n".join(md))
    paths["csv"].write_text(_csv(evaluation))
    paths["json"].write_text(json.dumps(evaluation.to_dict(), indent=1) + "\n")
    save_png(paths["curve"], accuracy_curve_image(evaluation))
    save_png(paths["histogram"], residual_histogram_image(evaluation))
    return paths


def detection_table(result: Mapping, names: Mapping[int, str] | None = None) -> str:
    """Markdown table of a detector evaluation (:func:`pymeshpose.train.detector.evaluate_detector`'s
    result): per object and over all, the targets, the detections counted, the correct ones (IoU >=
    the threshold), recall and precision in percent."""
    names = names or {}
    rows = [
        "| object | targets | detections | correct | recall [%] | precision [%] |",
        "|---|---:|---:|---:|---:|---:|",
    ]

    def line(label: str, c: Mapping) -> str:
        recall, precision = _cell(c["recall"], "pct"), _cell(c["precision"], "pct")
        return f"| {label} | {c['gt']} | {c['det']} | {c['tp']} | {recall} | {precision} |"

    for obj_id in sorted(result["objects"], key=int):
        label = f"{int(obj_id)} {names.get(int(obj_id), '')}".strip()
        rows.append(line(label, result["objects"][obj_id]))
    rows.append(line("**all**", result["all"]))
    return "\n".join(rows) + "\n"
