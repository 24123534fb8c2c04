"""Plots window in -> hand latency histograms written by `daemon --latency-out`.

    python bench/latency_plot.py OUT.png latency-quiet.csv latency-load.csv ...

One panel per CSV (its name after `latency-`), log count axis, with the p50 / p99 / max figures
and the 10 ms deadline of the 10 ms hop marked.
"""

import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def load(path: Path, name: str = "to_hand") -> list[tuple[float, int]]:
    with path.open() as f:
        return [(float(r["upper_ms"]), int(r["count"])) for r in csv.DictReader(f) if r["histogram"] == name]


def quantile(bins: list[tuple[float, int]], q: float) -> float:
    total = sum(n for _, n in bins)
    acc = 0
    for ms, n in bins:
        acc += n
        if acc >= q * total:
            return ms
    return bins[-1][0] if bins else 0.0


def main() -> None:
    out, paths = Path(sys.argv[1]), [Path(p) for p in sys.argv[2:] if Path(p).exists()]
    if not paths:
        sys.exit("no histogram files")
    fig, axes = plt.subplots(len(paths), 1, figsize=(9, 2.6 * len(paths)), sharex=True, squeeze=False)
    for ax, p in zip(axes[:, 0], paths):
        bins = load(p)
        name = p.stem.removeprefix("latency-")
        if not bins:
            ax.set_title(f"{name}: no samples")
            continue
        ax.bar([ms - 0.005 for ms, _ in bins], [n for _, n in bins], width=0.01, color="tab:blue")
        ax.set_yscale("log")
        ax.axvline(10.0, color="tab:red", linestyle="--", linewidth=1)
        total = sum(n for _, n in bins)
        ax.set_title(
            f"{name}: {total} commands, p50 {quantile(bins, 0.5):.2f} ms, p99 {quantile(bins, 0.99):.2f} ms, "
            f"p99.9 {quantile(bins, 0.999):.2f} ms, max {bins[-1][0]:.2f} ms",
            fontsize=9,
        )
        ax.set_ylabel("commands")
    axes[-1, 0].set_xlabel("window in -> command written to the hand, ms (dashed: the 10 ms hop)")
    axes[-1, 0].set_xlim(0, max(12.0, max(load(p)[-1][0] if load(p) else 0 for p in paths) + 0.5))
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main()
