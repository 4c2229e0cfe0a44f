"""The benchmark runs and reports the figures the results log quotes (no timing is asserted here:
speeds are the benchmark's to print, not a test's to judge)."""

import json
import math

from usv_marl import bench


def test_ddpg_bench_reports_every_update_and_its_baseline(capsys):
    bench.main(["--quick", "--only", "ddpg"])
    rows = [
        json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")
    ]
    rates = {r["impl"]: r for r in rows if r["name"] == "ddpg_updates_per_s"}
    assert set(rates) == {
        "plain_pytorch",
        "usv_marl_torchrl",
        "usv_marl_torchrl_fused_adam",
        "usv_marl_torchrl_loop_adam",
    }
    assert all(math.isfinite(r["value"]) and r["value"] > 0 for r in rates.values())
    ours = rates["usv_marl_torchrl"]
    assert ours["ratio_vs_plain_pytorch"] == ours["value"] / rates["plain_pytorch"]["value"]
    (breakdown,) = [r for r in rows if r["name"] == "ddpg_update_breakdown_ms"]
    assert breakdown["update_torchrl"] > breakdown["loss_forward_torchrl"] > 0
