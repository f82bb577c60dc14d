"""The depth table of issue #21: before / after post-training / constant, per test split and pixel class.

:func:`depth_report` runs the paper's nine metrics (:mod:`~geoalign_rl.geometry.metrics`) for every
model given and for the constant baseline (the median training depth everywhere) on each split:

* ``test``: held-out episodes of the training scenes;
* ``test_objects``: the episodes rendered with the policy evaluation's props only (held-out objects
  and layouts, see :mod:`~geoalign_rl.geometry.object_library`);

and, where the store has pixel classes (``classes.npy``), on each class's pixels of that split
(scene, opaque, transparent, thin, reflective; an image counts for a class when it has valid pixels
of it). A store without a split or without classes (written before they existed) gets that part
skipped, with the reason in ``report["skipped"]``. :func:`report_markdown` writes it as tables.

Example:
    >>> report = {"data": "DATA", "image_size": 28, "skipped": ["test_objects: no such split"],
    ...           "splits": {"test": {"images": 2, "rows": {"constant": {**dict.fromkeys(METRICS, 0.5), "images": 2}},
    ...                               "classes": {}}}}
    >>> print(report_markdown(report).splitlines()[0])
    ## test split of DATA: 2 images at 28x28
"""

from __future__ import annotations

from typing import Any

from geoalign_rl.geometry.dataset import RGBDDataset
from geoalign_rl.geometry.metrics import METRICS, format_table
from geoalign_rl.geometry.train import constant_baseline, evaluate

__all__ = ["EVAL_SPLITS", "CONSTANT_ROW", "depth_report", "report_markdown"]

EVAL_SPLITS = ("test", "test_objects")
CONSTANT_ROW = "constant (train median)"


def depth_report(ds: RGBDDataset, models: dict[str, Any], splits: tuple[str, ...] = EVAL_SPLITS, image_size: int = 518,
                 batch_size: int = 8, precision: str = "float32") -> dict[str, Any]:
    """``{"data", "image_size", "splits": {split: {"images", "rows", "classes"}}, "skipped": [why, ...]}``.

    ``rows`` maps each model name (then :data:`CONSTANT_ROW`) to its metrics and image count;
    ``classes`` maps each pixel class to rows of the same form.
    """
    report: dict[str, Any] = {"data": str(ds.path), "image_size": image_size, "splits": {}, "skipped": []}
    by_class = ds.classes is not None
    if not by_class:
        report["skipped"].append(f"per-class tables: {ds.path} has no pixel classes (classes.npy; rendered before they "
                                 "were stored): render it again for transparent / opaque / thin / reflective pixels")
    for split in splits:
        if split != "all" and split not in ds.splits:
            report["skipped"].append(f"{split}: {ds.path} has no {split!r} split (rendered without held-out objects: "
                                     "`geoalign geometry render --objects library --held-out-objects N`)")
            continue
        if ds.frames(split).size == 0:
            report["skipped"].append(f"{split}: the split has no frames")
            continue
        rows = {name: evaluate(model, ds, split, image_size, batch_size, precision, by_class=by_class)
                for name, model in models.items()}  # fmt: skip
        rows[CONSTANT_ROW] = constant_baseline(ds, split, image_size, by_class=by_class)
        classes: dict[str, dict[str, Any]] = {}
        for name, row in rows.items():
            for cls, metrics in row.pop("by_class", {}).items():
                classes.setdefault(cls, {})[name] = metrics
        report["splits"][split] = {"images": next(iter(rows.values()))["images"], "rows": rows,
                                   "classes": {c: classes[c] for c in ds.pixel_classes if c in classes}}  # fmt: skip
    return report


def report_markdown(report: dict[str, Any]) -> str:
    """The report as Markdown: per split its table, then one table per pixel class, then what was skipped."""
    size = report["image_size"]
    lines: list[str] = []
    for split, part in report["splits"].items():
        lines += [f"## {split} split of {report['data']}: {part['images']} images at {size}x{size}", "",
                  "Per-image metrics on valid pixels, averaged over images.", "", format_table(part["rows"]), ""]
        for cls, rows in part["classes"].items():
            images = next(iter(rows.values()))["images"]
            lines += [f"### {split}: {cls} pixels ({images} images with some)", "", format_table(rows), ""]
    for why in report["skipped"]:
        lines += [f"Skipped: {why}", ""]
    return "\n".join(lines).rstrip() + "\n"
