"""Worker sizing follows the CPUs this process may use — its affinity mask and its cgroup CPU
quota — not the host's CPU count (a 2-CPU container on a 64-core host must not start 64 workers).

The quota reader is checked on cgroup v1 and v2 file layouts as a container shows them (a nested
cgroup, a mount whose root is the container's own cgroup); the whole path is checked for real in
child processes: one with a reduced affinity mask, and — where this test may create cgroups (as
root, as CI runs) — one inside a cgroup limited to half a CPU.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from app.settings import cgroup_cpu_limit

PROBE = "from app.settings import Settings, usable_cpus; print(usable_cpus(), Settings().workers)"


def _fake(tmp: Path, cgroup: str, mountinfo: str, files: dict[str, str]) -> Path:
    proc = tmp / "proc"
    proc.mkdir(parents=True)
    (proc / "cgroup").write_text(cgroup)
    (proc / "mountinfo").write_text(mountinfo.replace("ROOT", str(tmp)))
    for rel, text in files.items():
        p = tmp / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return proc


def test_cgroup_v1_quota_of_a_nested_cgroup_and_its_parents(tmp_path: Path) -> None:
    proc = _fake(
        tmp_path,
        "4:cpu,cpuacct:/docker/abc/job\n3:memory:/docker/abc\n",
        "30 25 0:27 /docker/abc ROOT/cpu rw,nosuid - cgroup cgroup rw,cpu,cpuacct\n",
        {
            "cpu/job/cpu.cfs_quota_us": "-1\n",
            "cpu/job/cpu.cfs_period_us": "100000\n",
            "cpu/cpu.cfs_quota_us": "250000\n",
            "cpu/cpu.cfs_period_us": "100000\n",
        },
    )
    assert cgroup_cpu_limit(proc) == 2.5  # the container's limit binds (its job cgroup sets none)


def test_cgroup_v2_cpu_max(tmp_path: Path) -> None:
    proc = _fake(
        tmp_path,
        "0::/kubepods/pod1/c1\n",
        "40 30 0:35 / ROOT/unified rw - cgroup2 cgroup2 rw\n",
        {"unified/kubepods/pod1/c1/cpu.max": "max 100000\n", "unified/kubepods/pod1/cpu.max": "150000 100000\n"},
    )
    assert cgroup_cpu_limit(proc) == 1.5
    none = _fake(
        tmp_path / "n",
        "0::/a\n",
        "40 30 0:35 / ROOT/unified rw - cgroup2 cgroup2 rw\n",
        {"unified/a/cpu.max": "max 100000\n"},
    )
    assert cgroup_cpu_limit(none) is None


def _probe(preexec: object = None, prefix: list[str] | None = None) -> tuple[int, int]:
    env = {k: v for k, v in os.environ.items() if k != "CSFILTER_WORKERS"}
    out = subprocess.run(
        [*(prefix or []), sys.executable, "-c", PROBE],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        preexec_fn=preexec,
    )  # type: ignore[arg-type]
    assert out.returncode == 0, out.stderr
    cpus, workers = map(int, out.stdout.split())
    return cpus, workers


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this platform")
def test_the_affinity_mask_sets_the_worker_count() -> None:
    allowed = sorted(os.sched_getaffinity(0))
    full = _probe()
    assert full[0] <= len(allowed) and full[1] == max(1, full[0] - 1)
    one = _probe(preexec=lambda: os.sched_setaffinity(0, {allowed[0]}))
    assert one == (1, 1)


def test_a_real_cgroup_quota_sets_the_worker_count(tmp_path: Path) -> None:
    mount = next(
        (
            line.split()[4]
            for line in Path("/proc/self/mountinfo").read_text().splitlines()
            if " - cgroup " in line and "cpu" in line.split(" - ")[1].split()[2].split(",")
        ),
        None,
    )
    if mount is None or not os.access(mount, os.W_OK):
        pytest.skip("no writable cgroup v1 cpu controller here (needs root; CI runs as root)")
    group = Path(mount) / f"csfilter-test-{uuid.uuid4().hex[:8]}"
    try:
        group.mkdir()
        (group / "cpu.cfs_period_us").write_text("100000")
        (group / "cpu.cfs_quota_us").write_text("50000")  # half a CPU
    except OSError as e:
        with contextlib.suppress(OSError):
            group.rmdir()
        pytest.skip(f"cannot create a cgroup here: {e}")
    try:
        cpus, workers = _probe(prefix=["sh", "-c", f'echo $$ > {group}/cgroup.procs && exec "$0" "$@"'])
        assert (cpus, workers) == (1, 1)
    finally:
        with contextlib.suppress(OSError):
            group.rmdir()
