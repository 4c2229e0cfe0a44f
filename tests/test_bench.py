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


def test_every_figure_names_the_cpu_and_compiled_env_rows_their_codegen(monkeypatch, capsys):
    """The ddpg group's rows carry lscpu's model name; the envs' default rows (compiled) carry
    the code generation settings of this machine and the eager rows none (runners faked: no
    env is built or compiled here)."""
    from usv_marl.compilation import codegen_options
    from usv_marl.envs import throughput
    from usv_marl.provenance import cpu_model

    bench.main(["--quick", "--only", "ddpg"])
    rows = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    assert rows and all(r["cpu"] == cpu_model() for r in rows)

    def fake(name):
        def runner(*args):
            config = args[1] if len(args) > 1 else args[0]
            return lambda steps: {"name": name, "value": 1.0, "config": config, "device": "cpu"}

        return runner

    monkeypatch.setattr(throughput, "pettingzoo_runner", fake("pettingzoo_env_steps_per_s"))
    monkeypatch.setattr(throughput, "torchrl_runner", fake("torchrl_env_agent_steps_per_s"))
    out = throughput.bench_envs(sizes=(1,), with_anchors=False, startup=False, rounds=1)
    by_config = {(r["name"], str(r["config"])): r for r in out}
    assert len(by_config) == 4
    for (_, config), r in by_config.items():
        if config == throughput.DEFAULT:
            assert r["codegen_options"] == codegen_options()
        else:
            assert "codegen_options" not in r
