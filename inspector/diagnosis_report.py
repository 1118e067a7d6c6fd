"""``priorlens diagnose``: the localisation error of the shipped decoders split along and across
the camera ray, by distance band and by decoder block, as a Markdown page and a figure
(model/detector/diagnosis.py defines the measure)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from inspector.plots import line_plot, png_bytes
from model.atomic import atomic_write_bytes, atomic_write_text
from model.detector.diagnosis import localisation_errors
from model.detector.loading import load_detector
from model.detector.variants import ALL_PRIORS, VANILLA, label
from model.detector.zoo import available


def build_diagnosis(folder: Path, logs, priors_of, out: Path, variants: list[str] | None = None) -> str:
    """Evaluate every shipped variant (or ``variants``) of ``folder`` and write ``out`` (Markdown)
    with ``<out stem>-layers.png`` beside it; returns the text."""
    shipped = available(folder)
    chosen = variants or list(shipped)
    lines = [
        "# Where the localisation error lies",
        "",
        f"`priorlens diagnose` on {sum(len(log) for log in logs)} frames of {len(logs)} logs. For each true",
        "object within 50 m, the confident query (score >= 0.3) nearest to it in BEV, if within 4 m;",
        "its BEV centre error split against the ray from the camera that looks most directly at the",
        "object: |along| (depth) and across, medians in metres. Crowd: the queries of the object's",
        "class within 2 m of it that score at least 0.05 (mean per object); best: the best score of",
        "any query within 2 m (median). Many queries on one object share its score: the set loss",
        "makes one of them positive and the rest negative. AP: AP at BEV IoU 0.1 on the objects of",
        "the band (ground truth within 1 m of its edges ignored); a variant can win every band and",
        "lose the AP over all distances when its scores rank one band's objects below another's",
        "false positives.",
        "",
    ]
    curves = {}
    for variant in chosen:
        model, _ = load_detector(shipped[variant])
        summary = localisation_errors(model, logs, priors_of, progress=True)["summary"]
        lines += [f"## {label(variant)}", ""]
        lines.append("| class | band (m) | objects | found | along (m) | across (m) | crowd | best | AP |")
        lines.append("|---|---|---:|---:|---:|---:|---:|---:|---:|")
        for cls, s in summary.items():
            for b in s["bands"]:
                lo, hi = b["band"]
                lines.append(
                    f"| {cls} | {lo:.0f}-{hi:.0f} | {b['objects']} | {100 * b['found']:.0f} % | "
                    f"{b['along_m']:.2f} | {b['across_m']:.2f} | {b['crowd']:.2f} | {b['best_score']:.2f} | "
                    f"{b.get('ap', float('nan')):.3f} |"
                )
        lines += ["", "By decoder block (0: the initial reference point), all distances:", ""]
        header = " | ".join(str(r["layer"]) for r in summary["vehicle"]["layers"])
        lines += [f"| class, error | {header} |", "|---|" + "---:|" * len(summary["vehicle"]["layers"])]
        for cls, s in summary.items():
            for part in ("along_m", "across_m"):
                row = " | ".join(f"{r[part]:.2f}" for r in s["layers"])
                lines.append(f"| {cls}, {part[:-2]} | {row} |")
                layers = np.array([r["layer"] for r in s["layers"]], dtype=float)
                if variant in (VANILLA, ALL_PRIORS):  # the figure: the rays without and with the priors
                    name = f"{label(variant)} {cls[0].upper()} {part[:-2]}"
                    curves[name] = (layers, np.array([r[part] for r in s["layers"]]))
        lines.append("")
    figure = out.with_name(out.stem + "-layers.png")
    if curves:
        image = line_plot(curves, "median BEV error (m) per decoder block", log_y=False, size=(720, 400))
        atomic_write_bytes(figure, png_bytes(image))
        lines += [f"![error per decoder block]({figure.name})", ""]
    text = "\n".join(lines) + "\n"
    atomic_write_text(out, text)
    return text
