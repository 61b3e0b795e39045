"""The evaluation's outputs: the quality bar (issue 4 §2), the markdown table, JSON, the SRA/CRA trade-off plot
(drawn with Pillow) and the preview of a few pairs."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..files import write_atomically
from .evaluator import BASELINE_ROW, DEFAULT_ROW, GUIDANCE_CURVE, REFERENCE_ROWS, KeptOutputs
from .clips import EvalClip
from .pairs import Pair

REAL_ROW = REFERENCE_ROWS[0].name
SRA_MIN, CRA_MIN = 0.60, 0.85
SKATE_MAX_FACTOR = 1.2  # x the real clips' foot-skate ratio
TSI_MAX_M = 0.25
CRA_MAX_DROP = 0.05  # below the baseline's CRA


@dataclass
class BarItem:
    criterion: str
    value: float
    threshold: float
    passed: bool
    higher_is_better: bool

    def shortfall(self) -> str:
        """By how much it fails ('' when it passes)."""
        if self.passed:
            return ""
        return f"{abs(self.value - self.threshold):.3f} {'below' if self.higher_is_better else 'above'}"


def quality_bar(rows: dict[str, dict[str, Any]]) -> list[BarItem]:
    """The bar for the shipped defaults' row, as far as the rows it compares with were run."""
    ours, real, base = rows.get(DEFAULT_ROW), rows.get(REAL_ROW), rows.get(BASELINE_ROW.name)
    if ours is None:
        return []
    items = [BarItem("SRA >= 60 %", ours["sra"], SRA_MIN, ours["sra"] >= SRA_MIN, True),
             BarItem("CRA >= 85 %", ours["cra"], CRA_MIN, ours["cra"] >= CRA_MIN, True)]  # fmt: skip
    if real is not None:
        limit = SKATE_MAX_FACTOR * real["foot_skate"]
        items.append(BarItem("foot skate <= 1.2 x real clips'", ours["foot_skate"], limit,
                             ours["foot_skate"] <= limit, False))  # fmt: skip
    if ours.get("tsi_m") is not None:
        items.append(BarItem("TSI <= 0.25 m (clips up to 10 s)", ours["tsi_m"], TSI_MAX_M, ours["tsi_m"] <= TSI_MAX_M,
                             False))  # fmt: skip
    if base is not None:
        items += [BarItem("FMD below the baseline's", ours["fmd"], base["fmd"], ours["fmd"] < base["fmd"], False),
                  BarItem("SRA above the baseline's", ours["sra"], base["sra"], ours["sra"] > base["sra"], True),
                  BarItem("CRA at most 5 points below the baseline's", ours["cra"], base["cra"] - CRA_MAX_DROP,
                          ours["cra"] >= base["cra"] - CRA_MAX_DROP, True)]  # fmt: skip
    return items


def _fmt(value: Any, percent: bool = False) -> str:
    if value is None:
        return "-"
    return f"{100 * value:.1f} %" if percent else f"{value:.3f}"


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    lines = ["| row | CRA | SRA | FMD | foot skate | floor contact | FSF (cm/frame) | TSI (m) | s / pair |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['name']} | {_fmt(r['cra'], True)} | {_fmt(r['sra'], True)} | {r['fmd']:.2f} | "
                     f"{_fmt(r['foot_skate'], True)} | {_fmt(r.get('foot_contact'), True)} | "
                     f"{r['fsf_cm_per_frame']:.2f} | {_fmt(r['tsi_m'])} | "
                     f"{_fmt(r['seconds_per_pair'])} |")  # fmt: skip
    return "\n".join(lines)


def markdown_bar(items: Sequence[BarItem]) -> str:
    lines = ["| criterion | value | threshold | result |", "|---|---:|---:|---|"]
    for item in items:
        result = "pass" if item.passed else f"**fail** ({item.shortfall()})"
        lines.append(f"| {item.criterion} | {item.value:.3f} | {item.threshold:.3f} | {result} |")
    return "\n".join(lines)


def markdown_families(families: dict[str, dict[str, Any]]) -> str:
    """Per rig family and setting: self-transfer (mm, root-relative, 20 fps) beside the VAE floor, contact
    agreement, and cross-family style transfer (SRA, the results' distance from their contents, and the share of
    results classified with their content's own style)."""
    lines = ["| family | clips | VAE floor mean / wrists / feet | setting | self-transfer mean / wrists / feet | "
             "contact agreement | cross-family SRA | cross-family result from content (mm) | "
             "cross-family results in the content's own style |",
             "|---|---:|---|---|---|---:|---:|---:|---:|"]  # fmt: skip
    for family, entry in families.items():
        floor = entry["vae_floor"]
        floor_text = f"{floor['mean_mm']:.0f} / {floor['wrists_mm']:.0f} / {floor['feet_mm']:.0f}"
        for label, figures in entry["settings"].items():
            apart = figures.get("cross_family_content_mm")
            lines.append(f"| {family} | {entry['clips']} | {floor_text} | {label} | "
                         f"{figures['mean_mm']:.0f} / {figures['wrists_mm']:.0f} / {figures['feet_mm']:.0f} | "
                         f"{_fmt(figures['contact_agreement'], True)} | {_fmt(figures.get('cross_family_sra'), True)}"
                         f" | {'-' if apart is None else f'{apart:.0f}'}"
                         f" | {_fmt(figures.get('cross_family_kept_own_style'), True)} |")  # fmt: skip
    return "\n".join(lines)


def markdown_cross_rig(consistency: dict[str, dict[str, Any]]) -> str:
    """Cross-rig consistency per kind of pair: the two readings of one motion and their results (mm)."""
    lines = ["| one motion on | pairs | content apart (mm) | results apart (mm) |", "|---|---:|---:|---:|"]
    for kind, entry in consistency.items():
        lines.append(f"| {kind} | {entry['pairs']} | {entry['content_mm']:.0f} | {entry['result_mm']:.0f} |")
    return "\n".join(lines)


def markdown_report(report: dict[str, Any]) -> str:
    ceiling = report["classifier_accuracy"]
    parts = [
        "# mcm-ldm eval",
        "",
        f"Model `{report['model']}`, {report['pairs']} pairs from the {report['split']} split (seed {report['seed']})"
        f"{', quick mode' if report['quick'] else ''}; {report['wall_seconds']:.0f} s in all. Weights (sha256): "
        + ", ".join(f"{name} {digest}" for name, digest in report["model_weights_sha256"].items())
        + ". Backends: "
        + ", ".join(f"{model} {name}" for model, name in report["backends"].items())
        + ".",
        "",
        f"Classifier accuracy on {ceiling['clips']} real {report['split']} clips (the ceiling of CRA / SRA): "
        f"content {100 * ceiling['content']:.1f} %, style {100 * ceiling['style']:.1f} %. "
        f"FMD reference: {report['reference_clips']} real training clips of the pairs' (content, style) targets.",
        "",
        markdown_table(report["rows"]),
        "",
        "## Quality bar (the shipped defaults' row)",
        "",
        markdown_bar([BarItem(**item) for item in report["bar"]]),
        "",
    ]
    if report.get("families"):
        parts += ["## Rig families: self-transfer and cross-family style transfer", "",
                  markdown_families(report["families"]), ""]  # fmt: skip
    if report.get("cross_rig"):
        parts += ["## Cross-rig consistency: one motion read from two rigs, styled the same way", "",
                  markdown_cross_rig(report["cross_rig"]), ""]  # fmt: skip
    if report.get("strength_rule") is not None:
        parts += [f"Default-strength rule (lowest swept strength with SRA >= max(SRA at 1 - 3 points, 85 %)): "
                  f"{report['strength_rule']:g} (configured default: {report['default_strength']:g}).", ""]
    if report.get("detail_rule") is not None:
        parts += [f"Default-detail rule (highest swept detail with SRA >= SRA at detail 0 - 3 points): "
                  f"{report['detail_rule']:g} (configured default: {report['default_detail']:g}).", ""]
    return "\n".join(parts)


def write_report(out_dir: Path, report: dict[str, Any]) -> list[Path]:
    """``report.json`` and ``report.md`` in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out_dir / "report.json", out_dir / "report.md"
    write_atomically(json_path, lambda tmp: tmp.write_text(json.dumps(report, indent=1) + "\n"))
    write_atomically(md_path, lambda tmp: tmp.write_text(markdown_report(report)))
    return [json_path, md_path]


# ---------------------------------------------------------------------------------------------------------------
# The trade-off plot
# ---------------------------------------------------------------------------------------------------------------

PLOT_SIZE = (640, 480)
PLOT_MARGIN = (70, 40, 40, 60)  # left, top, right, bottom
CURVE_COLOR = (31, 119, 180)
POINT_COLORS = {"reference": (120, 120, 120), "baseline": (214, 39, 40), "ablation": (44, 160, 44),
                "ours": (31, 119, 180)}  # fmt: skip


def plot_tradeoff(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """SRA (y) against CRA (x), both 0..100 %: the guidance curve of our model (joined), the other rows as points."""
    from PIL import Image, ImageDraw, ImageFont

    image = Image.new("RGB", PLOT_SIZE, "white")
    draw = ImageDraw.Draw(image)
    font = ImageFont.load_default()
    left, top, right, bottom = PLOT_MARGIN
    width, height = PLOT_SIZE[0] - left - right, PLOT_SIZE[1] - top - bottom

    def xy(cra: float, sra: float) -> tuple[float, float]:
        return left + cra * width, top + (1.0 - sra) * height

    for tick in np.linspace(0.0, 1.0, 6):
        x, y = xy(tick, tick)
        draw.line([(x, top), (x, top + height)], fill=(230, 230, 230))
        draw.line([(left, y), (left + width, y)], fill=(230, 230, 230))
        draw.text((x - 10, top + height + 6), f"{100 * tick:.0f}", fill="black", font=font)
        draw.text((left - 28, y - 6), f"{100 * tick:.0f}", fill="black", font=font)
    draw.rectangle([left, top, left + width, top + height], outline="black")
    draw.text((left + width / 2 - 40, PLOT_SIZE[1] - 28), "CRA (content kept), %", fill="black", font=font)
    draw.text((8, top - 20), "SRA (style taken), %", fill="black", font=font)

    by_name = {r["name"]: r for r in rows}
    curve = [by_name[name] for name in GUIDANCE_CURVE if name in by_name]
    if len(curve) > 1:
        draw.line([xy(r["cra"], r["sra"]) for r in curve], fill=CURVE_COLOR, width=2)
    for r in rows:
        if r["group"] == "ours" and r["name"] not in GUIDANCE_CURVE:
            continue
        x, y = xy(r["cra"], r["sra"])
        color = POINT_COLORS.get(r["group"], (0, 0, 0))
        draw.ellipse([x - 4, y - 4, x + 4, y + 4], fill=color)
        label = f"g {r['guidance']:g}" if r["name"] in GUIDANCE_CURVE else r["name"].split(" (")[0]
        text_width = draw.textlength(label, font=font)
        left_of_point = x + 6 + text_width > PLOT_SIZE[0] - 4
        draw.text((x - 6 - text_width if left_of_point else x + 6, y - 6), label, fill=color, font=font)
    write_atomically(path, lambda tmp: image.save(tmp, format="PNG"))
    return path


def write_preview(path: Path, pairs: Sequence[Pair], kept: KeptOutputs, panels: Sequence[tuple[str, str]],
                  clip_joints: Callable[[EvalClip], np.ndarray], size_px: int = 200) -> Path:  # fmt: skip
    """One row of panels per pair: content | style | each (row name, panel label) of ``panels`` in ``kept``."""
    from ..preview import PreviewClip, render_preview

    clips = []
    for pair in pairs:
        content_name, style_name = pair.target
        clips.append(PreviewClip(f"{pair.index}: content {content_name}", clip_joints(pair.content)))
        clips.append(PreviewClip(f"style {style_name} ({pair.style.content})", clip_joints(pair.style)))
        clips += [PreviewClip(label, kept[(pair.index, row)]) for row, label in panels if (pair.index, row) in kept]
    return render_preview(clips, path, size_px=size_px, progress=False)
