"""The benchmark harness (benchmarks/_harness.py) and what the bench scripts take from it.

The machine description tells the CPU kinds of SPEC section 7 apart (first-generation Zen's
128-bit FP units set other targets), an ISA limit reaches XLA and numba in a child process,
RESULTS.md sections are numbered and say their CPU, the peers take the rig of the config
(coil resistance included), and the engine-overhead baseline counts the averaged model's
steps with its own step.
"""

import dataclasses
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import _harness as H
import run_all

BENCH = H.HERE

ZEN1 = """processor	: 0
vendor_id	: AuthenticAMD
cpu family	: 23
model		: 1
model name	: AMD EPYC 7551 32-Core Processor
flags		: fpu sse sse2 ssse3 fma sse4_1 sse4_2 avx f16c avx2 bmi2

processor	: 1
vendor_id	: AuthenticAMD
"""
XEON = """vendor_id	: GenuineIntel
cpu family	: 6
model		: 85
model name	: Intel(R) Xeon(R) Processor
flags		: fpu sse sse2 sse4_2 avx avx2 fma avx512f avx512dq
"""


@pytest.mark.parametrize(
    ("vendor", "family", "model", "flags", "bits"),
    [
        ("AuthenticAMD", 23, 1, {"avx2", "fma"}, 128),  # Zen (Naples)
        ("AuthenticAMD", 23, 8, {"avx2", "fma"}, 128),  # Zen+
        ("AuthenticAMD", 23, 49, {"avx2", "fma"}, 256),  # Zen 2 (Rome)
        ("AuthenticAMD", 25, 1, {"avx2", "fma"}, 256),  # Zen 3 (Milan)
        ("AuthenticAMD", 25, 17, {"avx2", "fma", "avx512f"}, 256),  # Zen 4 (Genoa)
        ("GenuineIntel", 6, 85, {"avx2", "fma", "avx512f"}, 512),
        ("GenuineIntel", 6, 60, {"avx", "avx2", "fma"}, 256),
        ("ARM", None, None, set(), None),
    ],
)
def test_fp_unit_width_by_cpu(vendor, family, model, flags, bits):
    got, why = H.fp_unit_width(vendor, family, model, flags)
    assert got == bits, why
    assert why


def test_machine_from_cpuinfo_and_the_targets_of_its_kind():
    zen1 = H.Machine.current(env={}, cpuinfo=ZEN1)
    assert (zen1.vendor, zen1.family, zen1.model) == ("AuthenticAMD", 23, 1)
    assert zen1.cpu == "AMD EPYC 7551 32-Core Processor"
    assert zen1.isa == ("SSE4.2", "AVX", "AVX2", "FMA")
    assert zen1.kind == "AVX2+FMA, 128-bit FP units"
    assert "family 23 model 1" in zen1.line() and "ISA limit: none" in zen1.line()
    xeon = H.Machine.current(env={}, cpuinfo=XEON)
    assert xeon.kind == "AVX-512F, 512-bit FP units"
    # SPEC section 7: 128-bit FP units lower the numba targets, nothing else
    t1, tx = run_all.targets(zen1), run_all.targets(xeon)
    assert (t1["numba_prange"], tx["numba_prange"]) == (1.2, 2.0)
    assert {k: v for k, v in t1.items() if k != "numba_prange"} == {
        k: v for k, v in tx.items() if k != "numba_prange"
    }
    assert run_all.sweep_targets(zen1)["numba_prange"] == 1.0
    assert run_all.sweep_targets(xeon)["numba_prange"] == 1.5
    # the hand-fused reference asks for 512-bit vectors only where AVX-512F may be used
    assert run_all.best_width(xeon) == run_all.W512
    assert run_all.best_width(zen1) == ""
    limited = H.Machine.current(env=H.child_env(isa="AVX2"), cpuinfo=XEON)
    assert run_all.best_width(limited) == ""
    assert "limited: XLA --xla_cpu_max_isa=AVX2, numba NUMBA_CPU_NAME=haswell" in limited.kind
    assert H.Machine.from_dict(limited.to_dict()) == limited


def test_child_env_limits_the_isa_and_merges_xla_flags():
    env = H.child_env(cores=2, isa="avx2", xla_flags=["--xla_cpu_prefer_vector_width=256"])
    flags = env["XLA_FLAGS"].split()
    assert "--xla_cpu_max_isa=AVX2" in flags
    assert "--xla_force_host_platform_device_count=2" in flags
    assert "--xla_cpu_prefer_vector_width=256" in flags
    # numba takes the host's features unless NUMBA_CPU_FEATURES is set: it must be, empty
    assert env["NUMBA_CPU_NAME"] == "haswell" and env["NUMBA_CPU_FEATURES"] == ""
    assert env["NUMBA_NUM_THREADS"] == "2"
    assert env["PYTHONPATH"].split(":")[:2] == [str(BENCH.parent), str(BENCH)]
    merged = H.merge_xla_flags("--a=1 --b=2", "--a=3")
    assert merged == "--a=3 --b=2"
    with pytest.raises(ValueError, match="AVX512"):
        H.child_env(isa="AVX3")


@pytest.mark.skipif(
    " avx512f" not in (Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""),
    reason="needs an AVX-512 host to see the limit take 512-bit registers away",
)
def test_isa_limit_takes_effect_in_a_child():
    pytest.importorskip("numba")
    free = H.vector_registers(H.child_env())
    limited = H.vector_registers(H.child_env(isa="AVX2"))
    assert free["numba"] == "zmm" and limited["numba"] == "ymm"
    if shutil.which("objdump"):
        assert free["xla"] == "zmm" and limited["xla"] == "ymm"


def test_call_runs_a_function_in_a_fresh_interpreter():
    run = H.call("_harness:package_versions", ["numpy"])
    assert run.result["numpy"] == np.__version__
    assert run.wall > 0 and run.returncode == 0
    with pytest.raises(RuntimeError, match="AttributeError"):
        H.call("_harness:no_such_function", None)


def test_results_sections_are_numbered_and_name_their_cpu(tmp_path):
    path = tmp_path / "RESULTS.md"
    m = H.Machine.current(env={}, cpuinfo=ZEN1)
    h1 = H.append_section("Early exit", ["| a |", "| --- |"], command="python x.py", machine=m,
                          path=path)  # fmt: skip
    h2 = H.append_section("Peers", "text", command="python y.py", machine=m, path=path)
    text = path.read_text()
    assert text.startswith("# Benchmark results\n\n## Current summary")
    assert h1.startswith("### L1. Early exit, ") and h2.startswith("### L2. Peers, ")
    assert text.index(h1) < text.index(h2)
    assert text.count("CPU: AMD EPYC 7551 32-Core Processor (AMD family 23 model 1)") == 2
    assert H.next_log_number("### L7. a\n### L17. b\n#### L99. not a log heading") == 18
    assert H.command_line("run_all.py", ["--json", "/some/where/x.json", "--set", "a b"]) == (
        "python benchmarks/run_all.py --json <scratch>/x.json --set 'a b'"
    )


def test_comparison_takes_each_peer_at_its_best():
    m = H.Machine.current(env={}, cpuinfo=XEON)

    def row(peer, B, walls, cores=2):
        return dict(peer=peer, B=B, cores=cores, walls=walls, round_walls=[walls])

    rows = {
        "project": row("project", 100, [1.0]),
        "jax_fused": row("jax_fused", 100, [2.0]),
        "jax_fused_w256": row("jax_fused", 100, [1.5]),  # faster: the reference
        "jax_fused_1core": row("jax_fused", 100, [0.1], cores=1),  # not a 2-core row
        "numba_prange": row("numba_prange", 50, [0.25]),
    }
    c = run_all.Comparison(m, 1000, rows)
    assert c.reference("jax_fused") == "jax_fused_w256"
    assert c.ratios == pytest.approx({"jax_fused": 1.5, "numba_prange": 0.5})
    assert c.reference("scipy_ivp") is None
    # a variant of the peer (Q by sqrt and divide) that is faster still takes over
    rows["jax_fused_sqrt"] = row("jax_fused_sqrt", 100, [1.2])
    rows["diffrax_fixed_sqrt"] = row("diffrax_fixed_sqrt", 10, [0.5])
    c = run_all.Comparison(m, 1000, rows)
    assert c.reference("jax_fused") == "jax_fused_sqrt"
    assert c.reference("diffrax_fixed") == "diffrax_fixed_sqrt"
    assert c.ratios["jax_fused"] == pytest.approx(1.2)


def test_peers_take_the_configs_rig_coil_resistance_included():
    import peers as PB

    from sweep.config import config_from_dict

    base = {"control": {"law": "feedback"}, "integrator": {"t_end": 0.5}}
    cfg = config_from_dict(base)
    doubled = config_from_dict({**base, "model": {"params": {"R": 21.8}}})
    p, q = PB.BenchProblem.from_config(cfg), PB.BenchProblem.from_config(doubled)
    assert q.R == 21.8 and q.model_params().R == 21.8
    assert dataclasses.replace(q, R=p.R) == p  # nothing else differs
    y0, i0, _ = PB.make_points(4, seed=2, prob=p)
    e_p = PB.project_metrics(y0, i0, p)["coil_energy"]
    e_q = PB.project_metrics(y0, i0, q)["coil_energy"]
    assert np.all(e_p > 0)
    np.testing.assert_allclose(e_q, 2 * e_p, rtol=1e-12)
    large = PB.BenchProblem.from_config(config_from_dict({**base, "model": {"magnets": "large"}}))
    assert large == PB.BenchProblem.from_preset("large", t_end=0.5)
    with pytest.raises(ValueError, match=r"control\.law = 'feedback_decay'"):
        PB.BenchProblem.from_config(config_from_dict({}))


def test_engine_overhead_baseline_counts_the_averaged_models_steps():
    import bench_engine_overhead as BEO

    from sweep.config import config_from_dict
    from sweep.store import Grid

    cfg = config_from_dict(
        {
            "model": {"kind": "averaged"},
            "integrator": {"t_end": 2.0},
            "grid": {"E0": [10.0, 30.0], "P0": 0.1, "Delta0": [0.0, 3.0], "i0": 0.35, "eta": 0.2},
        }
    )
    grid = Grid.from_config(cfg)
    steps, _ = BEO._eval_chunk((cfg, grid, 0))
    # every trajectory runs 2 s of averaged_dt = 0.1 s steps at most: 4 x 20 in all
    assert 0 < steps <= grid.size * round(2.0 / cfg.integrator.averaged_dt)
    from sweep.engine.batch import evaluate_points

    t_stop = evaluate_points(cfg, grid.points(0), pad_to=grid.capacity)["t_stop"]
    assert steps == int(np.rint(np.asarray(t_stop) / cfg.integrator.averaged_dt).sum())


@pytest.mark.slow
@pytest.mark.parametrize(
    "script",
    [
        "run_all.py",
        "bench_early_exit.py",
        "bench_float32.py",
        "bench_memory.py",
        "bench_engine_overhead.py",
        "bench_averaged.py",
        "bench_robustness.py",
        "bench_step_cost.py",
    ],
)
def test_every_benchmark_script_runs_quick(script, tmp_path):
    """A smoke run of each script: it finishes, prints its table and appends nothing."""
    results = tmp_path / "RESULTS.md"
    proc = subprocess.run(
        [sys.executable, str(BENCH / script), "--quick", "--results", str(results)],
        env=H.child_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| --- |" in proc.stdout or "|---|" in proc.stdout
    assert "CPU: " in proc.stdout
    assert not results.exists()


@pytest.mark.slow
def test_compare_runs_a_peer_set_in_one_process_under_an_isa_limit():
    pytest.importorskip("numba")
    c = run_all.compare(["numba_prange", "numpy_vec"], B=64, t_end=1.0, rounds=2, repeats=1,
                        isa="AVX2")  # fmt: skip
    assert set(c.ratios) == {"numba_prange", "numpy_vec"}
    assert c.machine.xla_max_isa == "AVX2"
    assert all(len(r["round_walls"]) == 2 for r in c.rows.values())
    assert all(a["agree"] == 1.0 for a in c.agree.values())
    assert "| numba_prange (numba_prange) |" in c.markdown()


def test_peak_is_cores_lanes_fma_units_and_clock():
    zen1 = H.Machine.current(env={}, cpuinfo=ZEN1)
    xeon = H.Machine.current(env={}, cpuinfo=XEON)
    p1 = H.peak_gflops(zen1, 2.0, cores=2)
    assert (p1["lanes"], p1["fma_units"]) == (2, 2)  # 128-bit units: 2 float64 lanes
    assert p1["gflops"] == pytest.approx(2 * 2 * 2 * 2 * 2.0)
    px = H.peak_gflops(xeon, 3.0, cores=1)
    assert px["lanes"] == 8 and px["gflops"] == pytest.approx(8 * 2 * 2 * 3.0)
    assert "GFLOP/s" in px["text"]


def test_clock_from_a_dependent_integer_chain_is_plausible():
    pytest.importorskip("numba")
    ghz = H.measure_clock_ghz(n=10**7, repeats=3)
    assert 0.5 < ghz < 7.0, ghz


def _jax_part_child(payload):
    """In a fresh interpreter: the project's row on two pinned processes and in this one."""
    import peers as PB
    import run_all

    prob = PB.BenchProblem.from_preset(t_end=0.5)
    y0, i0, _ = PB.make_points(payload["n"], 3, prob)
    spec = {"name": "project", "peer": "project", "cores": 2}
    call, close = run_all.pinned_pools(spec, prob, y0, i0)
    try:
        pooled, _, cpu = call()
    finally:
        close()
    alone = PB.project(y0, i0, prob)
    return {
        "pooled": [bool(v) for v in pooled.labels],
        "alone": [bool(v) for v in alone.labels],
        "steps": [pooled.steps, alone.steps],
        "cpu": cpu,
    }


def test_jax_rows_on_pinned_processes_compute_what_one_process_does():
    """The JAX rows' default parallel method (one pinned process per core, each half of the
    batch) gives the labels and step counts of the whole batch in one process."""
    import os

    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("needs 2 cores")
    r = H.call("test_benchmark_harness:_jax_part_child", {"n": 24},
               env=H.child_env(extra={"PYTHONPATH": os.pathsep.join(
                   [str(Path(__file__).parent), H.child_env()["PYTHONPATH"]])})).result  # fmt: skip
    assert r["pooled"] == r["alone"] and len(r["pooled"]) == 24
    assert r["steps"][0] == r["steps"][1] > 0
    assert r["cpu"] > 0
