"""``make bench``'s bar chart, drawn from the report ``python -m carryjax.bench`` writes
(``bench.json``); ``python -m carryjax figures --bench`` calls it."""

from __future__ import annotations

from io import BytesIO
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt

from carryjax.run import io

matplotlib.use("Agg")  # files only, never a window


def bench_chart(bench: dict[str, Any], path: Path) -> None:
    """``make bench``'s bar chart: env steps/s and updates/s (log scale), from the report
    ``carryjax.bench`` writes (``bench.json``), as an atomically written PNG."""
    fig, (ax_env, ax_train) = plt.subplots(1, 2, figsize=(13, 4.8), width_ratios=(1, 1.6))
    env_rows = bench["env_steps"]
    bars = ax_env.bar(
        [f"{r['episodes']:,} ep\n{r['devices']} dev" for r in env_rows],
        [r["steps_per_s"] for r in env_rows],
        color="tab:blue",
    )
    ax_env.bar_label(bars, labels=[f"{r['steps_per_s']:.2g}" for r in env_rows], fontsize=7)
    ax_env.set_yscale("log")
    ax_env.set_ylabel("environment steps / s")
    ax_env.set_title("carryjax env, random actions")
    labels, values, colors = [], [], []
    for r in bench["train"]:
        labels.append(f"carryjax\n{r['seeds']} seed{'s' * (r['seeds'] > 1)}\n{r['devices']} dev")
        values.append(r["updates_per_s"])
        colors.append("tab:blue")
    peer_colors = {"numpy": "tab:gray", "rejax": "tab:orange", "sb3": "tab:green"}
    for name, p in bench["peers"].items():
        if "updates_per_s" in p:
            n, k = p["processes_n"], p["seeds_per_process"]
            labels.append(f"{name.split('_')[0]}\n{n} proc x\n{k} seed{'s' * (k > 1)}")
            values.append(p["updates_per_s"])
            colors.append(peer_colors.get(name.split("_")[0], "tab:red"))
    bars = ax_train.bar(labels, values, color=colors)
    ax_train.bar_label(bars, labels=[f"{v:,.0f}" for v in values], fontsize=7)
    products = bench.get("flops", {}).get("products_alone")
    if products:  # the ceiling if all but the update's matrix products cost nothing
        ax_train.axhline(products["updates_per_s"], color="tab:blue", ls="--", lw=1)
        ax_train.annotate(
            f"the update's matrix products alone, {products['devices']} dev: "
            f"{products['updates_per_s']:,.0f}",
            (0.99, products["updates_per_s"]),
            xycoords=("axes fraction", "data"),
            ha="right",
            va="bottom",
            fontsize=7,
            color="tab:blue",
        )
    ax_train.set_yscale("log")
    ax_train.set_ylabel("DQN updates / s (whole machine)")
    ax_train.set_title("training, paper settings (MLP 16-32, batch 50, 1 update/step)")
    ax_train.tick_params(axis="x", labelsize=7)
    for ax in (ax_env, ax_train):
        ax.grid(axis="y", which="both", alpha=0.3)
    m = bench["machine"]
    fig.suptitle(f"{m['cpu_model']}, {m['cores']} cores", fontsize=9)
    fig.tight_layout()
    buffer = BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    io.atomic_write_bytes(path, buffer.getvalue())
