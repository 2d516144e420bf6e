"""No [cluster] string adds a line to a job script (issue 22, B11): every string is one line
without control characters, a directive is one directive with its kind's prefix, the python
and the env values are shell-quoted. Whatever the strings, either the config is refused with
one line naming the key, or the script has exactly the expected directive lines, the
expected prologue and one worker command line with the expected arguments."""

from __future__ import annotations

import shlex
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from sweep.config import ConfigError, config_from_dict
from sweep.engine.cluster import ADDRESS_PLACEHOLDER, WORKER_ENV, job_script
from tests._cli import env, sweep_command

#: the prefix of a directive line, per batch kind
DIRECTIVE_PREFIX = {"slurm": "#SBATCH", "pbs": "#PBS"}
#: the header options a queue and an account give, per kind (dask-jobqueue's)
QUEUE_ACCOUNT = {"slurm": ("-p", "-A"), "pbs": ("-q", "-A")}
#: line breaks and other characters a string may use to break out of its line
NASTY = ["\n", "\r", "\r\n", "\t", "\x0b", "\x0c", "\x1c", "\x1e", "\x85", "\u2028", "\u2029",
         "\x00", "\x1b", "\x7f", "\u200b", "\u202e", ";", "$(id)", "`id`", "'", '"', " ", "\\",
         "#SBATCH ", "#PBS ", "touch PWNED"]  # fmt: skip
#: a valid value of each fuzzed key, so that a string reaches the script often
VALID = {
    "queue": ["short", "gpu,cpu"],
    "account": ["proj42"],
    "python": ["/opt/venv/bin/python", "/opt/my env/bin/python3"],
    "interface": ["ib0", "lo"],
    "address": ["tcp://10.0.0.1:8786", "10.0.0.1:8786"],
    "memory": ["8GB"],
    "walltime": ["02:30:00"],
    "log_directory": ["/scratch/logs"],
}


def text():
    """Strings of any characters and the pieces of NASTY, or of printable characters and the
    printable pieces (which a valid table may hold: they must come out quoted)."""
    anything = st.one_of(
        st.text(st.characters(exclude_categories=("Cs",)), max_size=8),
        st.sampled_from(NASTY),
        st.text("abc-_=/.:#", min_size=1, max_size=6),
    )
    printable = st.one_of(
        st.text(st.characters(exclude_categories=("Cc", "Cf", "Cs", "Zl", "Zp")), max_size=8),
        st.sampled_from([x for x in NASTY if x.isprintable()]),
    )
    return st.one_of(
        st.lists(anything, min_size=1, max_size=4).map("".join),
        st.lists(printable, min_size=1, max_size=4).map("".join),
    )


def directive(kind: str):
    prefix = DIRECTIVE_PREFIX[kind]
    return st.one_of(text(), text().map(lambda s: f"{prefix} -{s}"))


#: the keys (and parts of keys) one example fuzzes; every other key takes a valid value
FUZZED = [*VALID, "prologue", "env name", "env value", "directives"]


@st.composite
def clusters(draw):
    """A [cluster] table with any of its keys given, one of them fuzzed (its strings from
    ``text``), the others valid."""
    kind = draw(st.sampled_from(["slurm", "pbs"]))
    fuzzed = draw(st.sampled_from(FUZZED))
    cluster: dict = {"kind": kind, "cores": 2, "memory": "4GB"}

    def pick(part: str, valid):
        return draw(text() if part == fuzzed else valid)

    for key, values in VALID.items():
        if key == fuzzed or draw(st.booleans()):
            cluster[key] = pick(key, st.sampled_from(values))
    if fuzzed == "prologue" or draw(st.booleans()):
        n = draw(st.integers(1, 3))
        cluster["prologue"] = [
            pick("prologue", st.just("module load python/3.11")) for _ in range(n)
        ]
    if fuzzed in ("env name", "env value") or draw(st.booleans()):
        name = pick("env name", st.sampled_from(["OMP_PLACES", "MY_VAR"]))
        cluster["env"] = {name: pick("env value", st.just("/scratch/me/jax cache"))}
    if fuzzed == "directives" or draw(st.booleans()):
        valid = "--exclusive" if kind == "slurm" else "-l place=excl"
        n = draw(st.integers(1, 3))
        good = st.just(f"{DIRECTIVE_PREFIX[kind]} {valid}")
        cluster["directives"] = [draw(directive(kind) if fuzzed == "directives" else good)
                                 for _ in range(n)]  # fmt: skip
    return cluster


def parts(script: str, prefix: str) -> tuple[list[str], list[str], str]:
    """(header lines, prologue lines, worker command line) of a dask-jobqueue script."""
    lines = script.split("\n")
    assert script.splitlines() == lines[:-1], "a line break other than \\n"
    assert lines[0] == "#!/usr/bin/env bash" and lines[1] == "" and lines[-1] == ""
    k = 2
    while lines[k].startswith(prefix):
        k += 1
    return lines[2:k], lines[k:-2], lines[-2]


def check_script(cluster: dict, script: str) -> None:
    """The script of a valid [cluster] has exactly the expected lines and command."""
    kind = cluster["kind"]
    prefix = DIRECTIVE_PREFIX[kind]
    header, prologue, command = parts(script, prefix)
    # the reference: the same table without the strings that reach the header or the command
    plain = {k: v for k, v in cluster.items() if k not in ("queue", "account", "directives")}
    plain = {k: v for k, v in plain.items() if k not in ("python", "interface", "address")}
    ref_header, _, ref_command = parts(job_script(config_from_dict({"cluster": plain})), prefix)
    want = list(ref_header)
    for key, option in zip(("queue", "account"), QUEUE_ACCOUNT[kind], strict=True):
        if cluster.get(key) is not None:
            want.append(f"{prefix} {option} {cluster[key]}")
    directives = cluster.get("directives", [])
    assert sorted(header[: len(header) - len(directives)]) == sorted(want), script
    assert header[len(header) - len(directives) :] == directives, script
    exports = {**WORKER_ENV, **cluster.get("env", {})}
    assert prologue == [
        *(x for x in cluster.get("prologue", []) if x),
        *(f"export {k}={shlex.quote(v)}" for k, v in exports.items()),
    ], script
    for line, (k, v) in zip(prologue[-len(exports) :], exports.items(), strict=True):
        assert shlex.split(line) == ["export", f"{k}={v}"], line
    argv, ref_argv = shlex.split(command), shlex.split(ref_command)
    python = cluster.get("python") or sys.executable
    address = cluster.get("address") or ADDRESS_PLACEHOLDER
    interface = ["--interface", cluster["interface"]] if cluster.get("interface") else []
    assert argv == [python, *ref_argv[1:3], address, *ref_argv[4:], *interface], command


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(clusters())
def test_cluster_strings_are_refused_or_give_exactly_the_expected_script(cluster):
    try:
        cfg = config_from_dict({"cluster": cluster})
    except ConfigError as err:
        message = str(err)
        assert len(message.splitlines()) == 1 and message.startswith("cluster."), message
        event("refused")
        return
    event("a script")
    check_script(cluster, job_script(cfg))


@pytest.mark.parametrize(
    "table, key",
    [
        ('queue = "short\\ntouch PWNED"', "cluster.queue"),
        ('account = "proj42\\rtouch PWNED"', "cluster.account"),
        ('queue = "short -A other"', "cluster.queue"),
        ('directives = ["#SBATCH --exclusive\\ntouch PWNED"]', "cluster.directives[0]"),
        ('directives = ["--exclusive"]', "cluster.directives[0]"),
        ('directives = ["#PBS -l place=excl"]', "cluster.directives[0]"),
        ('directives = ["#SBATCH"]', "cluster.directives[0]"),
        ('env = {X = "1\\ntouch PWNED"}', "cluster.env.X"),
        ('env = {"X\\n" = "1"}', "cluster.env key"),
        ('prologue = ["module load x\\ntouch PWNED"]', "cluster.prologue[0]"),
        ('prologue = ["#SBATCH -p other"]', "cluster.prologue[0]"),
        ('python = "/opt/python\\u2028touch PWNED"', "cluster.python"),
        ('interface = "lo --preload evil"', "cluster.interface"),
        ('address = "tcp://10.0.0.1:8786 ; touch PWNED"', "cluster.address"),
        ('walltime = "01:00:00\\u0085touch PWNED"', "cluster.walltime"),
        ('log_directory = "/scratch/logs\\u200b"', "cluster.log_directory"),
    ],
)
def test_each_key_refuses_what_would_leave_its_line(table, key, tmp_path):
    from sweep.config import load_config

    (tmp_path / "c.toml").write_text(f'[cluster]\nkind = "slurm"\n{table}\n')
    with pytest.raises(ConfigError) as err:
        load_config(tmp_path / "c.toml")
    message = str(err.value)
    assert message.startswith(key) and len(message.splitlines()) == 1, message
    assert "touch PWNED" not in message, message  # nothing after a line break is echoed
    assert "allowed" in message, message


def test_directives_with_their_prefix_become_one_line_each():
    cluster = {
        "kind": "slurm",
        "cores": 2,
        "memory": "4GB",
        "directives": ["#SBATCH --exclusive", "#SBATCH --gres=gpu:1"],
    }
    script = job_script(config_from_dict({"cluster": cluster}))
    check_script(cluster, script)
    assert "#SBATCH #SBATCH" not in script
    pbs = {**cluster, "kind": "pbs", "directives": ["#PBS -l place=excl"]}
    assert "\n#PBS -l place=excl\n" in job_script(config_from_dict({"cluster": pbs}))


def test_sweep_jobscript_refuses_an_injected_line_and_prints_nothing_of_it(tmp_path):
    """The issue's reproduction through the real CLI: a newline in cluster.queue, in a
    directive and in an env value; each `sweep jobscript` exits 2 with one line naming the
    key and prints nothing of the injected command (stdout stays empty)."""
    tables = {
        "queue": 'queue = "short\\ntouch PWNED"',
        "directives": 'directives = ["#SBATCH --exclusive\\ntouch PWNED"]',
        "env": 'env = {X = "1\\rtouch PWNED"}',
    }
    procs = {}
    for name, table in tables.items():
        (tmp_path / f"{name}.toml").write_text(f'[cluster]\nkind = "slurm"\n{table}\n')
        procs[name] = subprocess.Popen(
            [*sweep_command(), "jobscript", f"{name}.toml"],
            cwd=tmp_path, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 2, (name, out, err)
        assert out == "", (name, out)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and f"cluster.{name}" in lines[0], (name, err)
        assert "PWNED" not in out + err, (name, err)
    assert not (tmp_path / "PWNED").exists()
