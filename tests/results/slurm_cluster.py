"""A one-node SLURM cluster for the tests: munged, slurmctld and slurmd on this machine,
with a generated ``slurm.conf`` and munge key in a temporary folder, stopped and removed when
the tests end (nothing is written outside that folder).

Debian's packages (``make slurm``: ``slurmctld``, ``slurmd``, ``slurm-client``, ``munge``)
provide the daemons. What a container without systemd or cgroups needs is set in the
configuration: process tracking by the process tree (``ProctrackType=proctrack/linuxproc``),
no task plugin (``TaskPlugin=task/none``), no accounting storage, each daemon run in the
foreground by the fixture on free TCP ports. Without an accounting database ``sacct`` —
which submitit asks for job states — can answer only from the job-completion log
(``JobCompType=jobcomp/filetxt``); a ``sacct`` on the
test's ``PATH`` answers submitit's one question (job id, state, node) from that log
(:data:`SACCT`; Debian's ``sacct --completion`` reads it but names an array task by its raw
job id); the scheduler, ``sbatch``, ``srun``, ``squeue`` and ``scancel`` are the packages'
own.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

# What submitit asks of sacct (``-o JobID,State,NodeList --parsable2 -j ID ...``), answered
# from slurmctld's job-completion log: Debian's sacct reads that log with --completion but
# names an array task by its raw job id, where submitit looks for ``ARRAYID_TASK``.
SACCT = r"""
import sys

fields, ids, args = ["JobID", "State", "NodeList"], set(), sys.argv[1:]
for i, a in enumerate(args):
    if a in ("-o", "--format") and i + 1 < len(args):
        fields = args[i + 1].split(",")
    elif a in ("-j", "--jobs") and i + 1 < len(args):
        ids.update(x.split("_")[0] for x in args[i + 1].split(","))
rows = []
try:
    lines = open("JOBCOMP").read().splitlines()
except OSError:
    lines = []
for line in lines:
    rec = dict(t.split("=", 1) for t in line.split() if "=" in t)
    task = rec.get("ArrayTaskId", "")
    array = rec.get("ArrayJobId", "")
    jid = f"{array}_{task}" if array and task.isdigit() and int(task) < 2**31 else rec["JobId"]
    if ids and jid.split("_")[0] not in ids:
        continue
    got = {"JobID": jid, "State": rec.get("JobState", ""), "NodeList": rec.get("NodeList", "")}
    rows.append("|".join(got.get(f, "") for f in fields))
print("|".join(fields))
print("\n".join(rows))
"""

COMMANDS = ("munged", "slurmctld", "slurmd", "sbatch", "scancel", "sacct", "squeue", "sinfo")
PARTITION = "tacmc"


def missing() -> list:
    """The SLURM / munge commands not found (on PATH or in /usr/sbin)."""
    path = os.environ.get("PATH", "") + os.pathsep + "/usr/sbin" + os.pathsep + "/sbin"
    return [c for c in COMMANDS if shutil.which(c, path=path) is None]


def _which(c: str) -> str:
    path = os.environ.get("PATH", "") + os.pathsep + "/usr/sbin" + os.pathsep + "/sbin"
    return shutil.which(c, path=path)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tail(path: Path, n: int = 5) -> str:
    try:
        return " | ".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no log)"


class Cluster:
    """Started by :meth:`start`; ``env`` is the environment a client command needs."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.procs: list = []
        self.munged_pid: int | None = None
        self.env: dict = {}

    def conf_text(self, node: str, ports: tuple) -> str:
        r = self.root
        user = os.environ.get("USER") or __import__("pwd").getpwuid(os.getuid()).pw_name
        mem_mb = int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**20 * 0.8)
        return f"""\
ClusterName=tacmctest
SlurmctldHost={node}(127.0.0.1)
SlurmUser={user}
SlurmdUser={user}
SlurmctldPort={ports[0]}
SlurmdPort={ports[1]}
AuthType=auth/munge
AuthInfo=socket={r}/munge/socket
CredType=cred/munge
StateSaveLocation={r}/state
SlurmdSpoolDir={r}/spool
SlurmctldPidFile={r}/slurmctld.pid
SlurmdPidFile={r}/slurmd.pid
SlurmctldLogFile={r}/log/slurmctld.log
SlurmdLogFile={r}/log/slurmd.log
PlugStackConfig={r}/plugstack.conf
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc={r}/jobcomp.txt
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/builtin
SlurmdParameters=config_overrides
MpiDefault=none
SwitchType=switch/none
ReturnToService=2
KillWait=5
NodeName={node} NodeAddr=127.0.0.1 CPUs={os.cpu_count() or 1} RealMemory={mem_mb} State=UNKNOWN
PartitionName={PARTITION} Nodes={node} Default=YES MaxTime=INFINITE State=UP
"""

    def start(self, timeout_s: float = 60.0) -> None:
        r = self.root
        for d in ("munge", "state", "spool", "log", "bin"):
            (r / d).mkdir(parents=True, exist_ok=True)
        os.chmod(r, 0o755)
        os.chmod(r / "munge", 0o755)  # munged: its socket's folder must be searchable by all
        key = r / "munge" / "munge.key"
        key.write_bytes(os.urandom(1024))
        key.chmod(0o400)
        (r / "plugstack.conf").write_text("")
        node = socket.gethostname().split(".")[0]
        conf = r / "slurm.conf"
        conf.write_text(self.conf_text(node, (_free_port(), _free_port())))
        sacct = r / "bin" / "sacct"
        sacct.write_text(f"#!{sys.executable}\n" + SACCT.replace("JOBCOMP", str(r / "jobcomp.txt")))
        sacct.chmod(0o755)
        self.env = {**os.environ, "SLURM_CONF": str(conf),
                    "PATH": f"{r / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}"}
        # --force: a test's temporary folder is private to its user, which munged would
        # otherwise refuse for a socket it serves to every user
        subprocess.run([_which("munged"), "--force", f"--socket={r}/munge/socket",
                        f"--key-file={key}", f"--log-file={r}/log/munged.log",
                        f"--pid-file={r}/munge/munged.pid", f"--seed-file={r}/munge/seed"],
                       check=True, capture_output=True, timeout=30)
        self.munged_pid = int((r / "munge" / "munged.pid").read_text().split()[0])
        for daemon in ("slurmctld", "slurmd"):
            args = [_which(daemon), "-D", "-f", str(conf)] + (["-i"] if daemon == "slurmctld"
                                                                else [])
            log = open(r / "log" / f"{daemon}.out", "wb")  # noqa: SIM115 - kept open for it
            self.procs.append(subprocess.Popen(args, env=self.env, stdout=log,
                                               stderr=subprocess.STDOUT))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            p = self.run("sinfo", "-h", "-o", "%t", "-p", PARTITION, check=False)
            if p.returncode == 0 and p.stdout.strip() in ("idle", "mix", "alloc"):
                return
            if any(proc.poll() is not None for proc in self.procs):
                break
            time.sleep(0.5)
        why = "; ".join(f"{n}: {_tail(r / 'log' / f'{n}.log')} {_tail(r / 'log' / f'{n}.out')}"
                        for n in ("slurmctld", "slurmd"))
        self.stop()
        raise RuntimeError(f"the one-node SLURM cluster did not come up in {timeout_s:g} s "
                           f"({why})")

    def run(self, *args, check: bool = True) -> subprocess.CompletedProcess:
        return subprocess.run([_which(args[0]) if args[0] != "sacct" else
                               str(self.root / "bin" / "sacct"), *args[1:]],
                              env=self.env, capture_output=True, text=True, timeout=60,
                              check=check)

    def jobs(self) -> list:
        """``[(job id, state)]`` of the jobs the controller knows (queued or running)."""
        p = self.run("squeue", "-h", "-o", "%i %T", check=False)
        return [tuple(ln.split()) for ln in p.stdout.splitlines() if ln.strip()]

    def finished(self) -> dict:
        """``{job id: state}`` from the job-completion log."""
        p = self.run("sacct", "-o", "JobID,State", "--parsable2", check=False)
        return dict(ln.split("|")[:2] for ln in p.stdout.splitlines()[1:] if "|" in ln)

    def stop(self) -> None:
        """Cancel every job, stop the daemons; the folder is left to the caller to remove."""
        if self.procs and all(p.poll() is None for p in self.procs):
            self.run("scancel", "-p", PARTITION, check=False)
            deadline = time.monotonic() + 30
            while self.jobs() and time.monotonic() < deadline:
                time.sleep(0.5)
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        self.procs = []
        if self.munged_pid:
            try:
                os.kill(self.munged_pid, 15)
            except ProcessLookupError:
                pass
            self.munged_pid = None
