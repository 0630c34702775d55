"""The report's summary: carryjax / peer ratios and the plain-text table ``make bench`` prints."""

from __future__ import annotations

from typing import Any

from carryjax.bench import timing, workload


def _train_rate(train: list[dict], seeds: int, devices: int | None = None) -> float:
    """Best updates/s of the fits of ``seeds`` seeds (on ``devices`` devices, or any)."""
    rates = [
        r["updates_per_s"]
        for r in train
        if r["seeds"] == seeds and (devices is None or r["devices"] == devices)
    ]
    return max(rates) if rates else float("nan")


def ratios(train: list[dict], peers: dict[str, Any]) -> dict[str, float]:
    """carryjax / peer: same seed count where both have it, and best against best."""

    def peer(name: str) -> float:
        return peers.get(name, {}).get("updates_per_s", float("nan"))

    best = max((r["updates_per_s"] for r in train), default=float("nan"))
    one = _train_rate(train, 1)
    eight = _train_rate(train, 8)
    sb3_best = timing.nanmax([peer("sb3_1_process"), peer("sb3_2_processes")])
    rejax_best = timing.nanmax([peer("rejax_1_seed"), peer("rejax_2_processes")])
    return {
        "numpy_1_seed": one / peer("numpy_1_process"),
        "rejax_1_seed": one / peer("rejax_1_seed"),
        "sb3_1_seed": one / peer("sb3_1_process"),
        "rejax_8_seeds": eight / peer("rejax_2_processes"),
        "best_vs_numpy": best / peer("numpy_1_process"),
        "best_vs_rejax_best": best / rejax_best,
        "best_vs_sb3_best": best / sb3_best,
    }


def _header(m: dict[str, Any]) -> list[str]:
    return [
        f"carryjax benchmark  {m['cpu_model']}, {m['cores']} cores, {m['memory_gib']} GiB, "
        f"jax {m['versions'].get('jax', '?')}, {len(m['jax_devices'])} host devices",
        f"workload: hard task, MLP {workload.HIDDEN[0]}->{workload.HIDDEN[1]}, "
        f"batch {workload.BATCH}, 1 update/step, "
        f"1 env/run, episodes of {workload.EPISODE_STEPS} steps",
    ]


def _env_lines(env_rows: list[dict]) -> list[str]:
    lines = [
        "environment steps/s (random actions, step_autoreset)",
        f"  {'episodes':>9} {'devices':>7} {'steps/s':>15} {'compile s':>10}",
    ]
    for r in env_rows:
        lines.append(
            f"  {r['episodes']:>9,} {r['devices']:>7} {r['steps_per_s']:>15,.0f} "
            f"{r['compile_seconds']:>10.1f}"
        )
    return lines


def _train_lines(train: list[dict], flops_per_update: int) -> list[str]:
    lines = [
        "carryjax training (fit.fit)",
        f"  {'seeds':>5} {'devices':>7} {'updates/s':>12} {'compile s':>10} {'steps/run':>9} "
        f"{'GFLOP/s':>8} {'peak RSS MiB':>12}",
    ]
    for r in train:
        lines.append(
            f"  {r['seeds']:>5} {r['devices']:>7} {r['updates_per_s']:>12,.0f} "
            f"{r['compile_seconds']:>10.1f} {r['steps_per_run']:>9,} "
            f"{timing.gflops(flops_per_update * r['updates_per_s'], 1.0):>8.2f} "
            f"{r['peak_rss_mib']:>12,.0f}"
        )
    return lines


def _peer_lines(peers: dict[str, Any], ratios: dict[str, Any]) -> list[str]:
    lines = ["", "peers (same workload)", f"  {'system':<20} {'updates/s':>12} {'RSS MiB':>9}"]
    for name, p in peers.items():
        if "updates_per_s" in p:
            lines.append(f"  {name:<20} {p['updates_per_s']:>12,.1f} {p['peak_rss_mib']:>9,.0f}")
        elif "error" in p:
            lines.append(f"  {name:<20} failed: {p['error'][:60]}")
    lines += ["", "ratios carryjax / peer"]
    for name, value in ratios.items():
        lines.append(f"  {name:<22} " + (f"{value:>10,.1f}x" if value is not None else "n/a"))
    return lines


def _flops_lines(f: dict[str, Any]) -> list[str]:
    peak = f["peak_gflops"]
    lines = [
        f"FLOPs per update {f['per_update']['network']:,} "
        f"(network; Adam {f['per_update']['adam']:,} more)",
        "peak float32 matmul GFLOP/s: "
        + ", ".join(f"{k} {v:.1f}" for k, v in peak.items() if k != "peak"),
        f"best carryjax {f['achieved_gflops']:.2f} GFLOP/s = {100 * f['fraction_of_peak']:.3f}% "
        f"of peak {peak['peak']:.1f}",
    ]
    products = f.get("products_alone")
    if products:
        lines.append(
            f"the update's {products['products_per_update']} matrix products alone "
            f"({products['runs_per_device']} runs a device, {products['devices']} devices): "
            f"{products['updates_per_s']:,.0f} updates/s, {products['gflops']:.1f} GFLOP/s; "
            f"best carryjax is {100 * f['fraction_of_products_alone']:.0f}% of that"
        )
    return lines


def _footer(report: dict[str, Any]) -> list[str]:
    m = report["machine"]
    return [
        f"peak RSS of this process {report['memory']['main_peak_rss_mib']:,.0f} MiB; "
        f"total {report['total_seconds']:.0f} s",
        "load average (1 min) at start {:.2f}, at end {:.2f} ({} cores)".format(
            (m.get("load_average_at_start") or [float("nan")])[0],
            (report.get("load_average_at_end") or [float("nan")])[0],
            m["cores"],
        ),
    ]


def format_table(report: dict[str, Any]) -> str:
    """The report as a plain-text table (what ``make bench`` prints)."""
    if report.get("rate_only"):
        return format_rate(report)
    lines = [*_header(report["machine"]), "", *_env_lines(report["env_steps"]), ""]
    lines += _train_lines(report["train"], report["flops"]["per_update"]["network"])
    if report.get("rate"):  # reports of schema 1 have none
        lines.append(rate_line(report["rate"]))
    if report["peers"]:
        lines += _peer_lines(report["peers"], report["ratios"])
    lines += ["", *_flops_lines(report["flops"]), *_footer(report)]
    return "\n".join(lines)


def format_rate(report: dict[str, Any]) -> str:
    """A ``--rate`` report: the full rate a sweep divides by."""
    lines = [*_header(report["machine"]), "", rate_line(report["rate"])]
    lines.append(f"total {report['total_seconds']:.0f} s")
    return "\n".join(lines)


def rate_line(rate: dict[str, Any]) -> str:
    """The full rate of a ``training.bench_rate`` row, in one line."""
    return (
        f"full rate {rate['env_steps_per_s']:,.0f} environment steps/s ({rate['seeds']} runs "
        f"on {rate['devices']} devices, {rate['steps_per_run']:,} steps a run, updates in "
        f"{rate['updates_share']:.0%} of them)"
    )
