"""Plots window in -> hand latency histograms written by `daemon --latency-out`.

    python bench/latency_plot.py OUT.png latency-quiet.csv latency-load.csv ...

One panel per CSV (its name after `latency-`), log count axis, with the p50 / p99 / max figures
and the 10 ms deadline of the 10 ms hop marked; below them the hop over time of every run whose
`hop-<name>.csv` (seconds, hop_ms: the start, each change, the end) lies beside it.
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


def load_hops(path: Path) -> list[tuple[float, float]]:
    """(seconds, hop ms) steps, the last one the end of the run (its hop carried on)."""
    if not path.exists():
        return []
    with path.open() as f:
        rows = [(float(r["seconds"]), r["hop_ms"]) for r in csv.DictReader(f)]
    steps, last = [], None
    for t, hop in rows:
        last = float(hop) if hop else last
        if last is not None:
            steps.append((t, last))
    return steps


def main() -> None:
    out, paths = Path(sys.argv[1]), [Path(p) for p in sys.argv[2:] if Path(p).exists()]
    if not paths:
        sys.exit("no histogram files")
    hops = {p.stem.removeprefix("latency-"): load_hops(p.with_name("hop-" + p.stem.removeprefix("latency-") + ".csv")) for p in paths}
    hops = {k: v for k, v in hops.items() if v}
    rows = len(paths) + (1 if hops else 0)
    fig, axes = plt.subplots(rows, 1, figsize=(9, 2.6 * rows), squeeze=False)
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
    last = axes[len(paths) - 1, 0]
    last.set_xlabel("window in -> command written to the hand, ms (dashed: the 10 ms hop)")
    right = max(12.0, max(load(p)[-1][0] if load(p) else 0 for p in paths) + 0.5)
    for ax in axes[: len(paths), 0]:
        ax.set_xlim(0, right)
    if hops:
        ax = axes[-1, 0]
        for name, steps in hops.items():
            ax.step([t for t, _ in steps], [h for _, h in steps], where="post", label=name)
        ax.set_xlabel("seconds into the run")
        ax.set_ylabel("hop, ms")
        ax.set_title("the hop over time (the start, each change of the automatic hop)", fontsize=9)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main()
