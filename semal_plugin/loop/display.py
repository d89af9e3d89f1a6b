"""What a run prints in the terminal: its rounds as a table."""

from __future__ import annotations

from rich.table import Table


def rounds_table(metrics: dict) -> Table:
    t = Table(title="active learning rounds")
    for col in ("round", "labelled", "mIoU", "accuracy", "PSNR", "train s", "score s", "select s"):
        t.add_column(col, justify="right")
    for r in metrics["rounds"]:
        t.add_row(
            str(r["round"]),
            f"{100 * r['labelled_fraction']:.2f}%",
            "-" if r["miou"] is None else f"{100 * r['miou']:.2f}",
            "-" if r["accuracy"] is None else f"{100 * r['accuracy']:.2f}",
            "-" if r.get("psnr") is None else f"{r['psnr']:.2f}",
            f"{r['train_seconds']:.1f}",
            f"{r['score_seconds']:.2f}",
            f"{r['select_seconds']:.3f}",
        )
    return t
