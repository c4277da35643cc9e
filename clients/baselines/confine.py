"""Confining a process that is about to run model-written code: afterwards it may compute, and little else.

R*'s critics and reward modules (probe.py) are an LLM's Python, run on recorded states by the proposer.
The proposer is an agent and an MCP client: it runs in the agent sandbox (or unsandboxed, where bwrap is
missing), without root and without a writable /proc, so neither the oracle's reward sandbox (util-linux
`unshare` and the user `nobody`, which need root) nor a nested user namespace is available to it. What
every Linux kernel gives an unprivileged process instead is to take rights away from itself, for good
and for everything it starts. `confine()` does that, in the child, after its imports and before the
code runs:

- resource limits: address space, CPU seconds, no file may grow (RLIMIT_FSIZE 0), no core file;
- a seccomp filter (x86-64 and AArch64) under which every call that makes a process (fork, vfork, clone
  without CLONE_THREAD; clone3 answers ENOSYS, so a thread is still made with clone), runs a program
  (execve), opens a socket of any family (socket, socketpair: no UDP, no unix socket, no TCP), signals
  another process (kill, tkill; tgkill but of itself), traces or reads one (ptrace, process_vm_*,
  pidfd_*), or reaches the kernel's larger surfaces (io_uring, bpf, perf_event_open, userfaultfd, the
  keyrings, unshare, setns) fails with EPERM; a call made through another architecture's entry kills
  the process. So no fork bomb, no orphan that outlives the wall-clock kill, no datagram;
- Landlock, where the kernel has it (5.13 and later): no file or folder may be read, listed, written,
  made, removed or executed anywhere (ABI 4 on: no TCP bind or connect; ABI 6 on: no abstract unix
  socket, no signal out), so the code can read nothing to quote in an error or a number.

Both filters bind the calling thread and what it starts: the process must have one thread when it is
confined (`ConfinementError` otherwise), as it must run on an architecture the seccomp filter knows and
a kernel that takes it. Standard library only: the child loads this file by its path.
"""

from __future__ import annotations

import ctypes
import os
import platform
import resource
from dataclasses import dataclass

__all__ = ["Confinement", "ConfinementError", "confine"]


class ConfinementError(RuntimeError):
    """The process could not take its rights away (the message says which and why)."""


@dataclass(frozen=True)
class Confinement:
    """Which layers hold in the confined process."""

    landlock_abi: int
    """The kernel's Landlock ABI in force (0: none, so files stay readable)."""
    seccomp: bool


# seccomp (linux/seccomp.h, linux/filter.h, linux/audit.h)
_LD_W_ABS, _JEQ_K, _JSET_K, _JGE_K, _RET_K = 0x20, 0x15, 0x45, 0x35, 0x06
_ALLOW, _KILL_PROCESS, _ERRNO = 0x7FFF0000, 0x80000000, 0x00050000
_EPERM, _ENOSYS = 1, 38
_CLONE_THREAD = 0x00010000
_X32_BIT = 0x40000000
# Per architecture: its audit id, the seccomp and clone and clone3 and tgkill numbers, the denied calls.
_ARCHS = {
    "x86_64": (
        0xC000003E,
        {"seccomp": 317, "clone": 56, "clone3": 435, "tgkill": 234},
        {
            "socket": 41, "socketpair": 53, "fork": 57, "vfork": 58, "execve": 59, "execveat": 322,
            "kill": 62, "tkill": 200, "ptrace": 101, "process_vm_readv": 310, "process_vm_writev": 311,
            "pidfd_open": 434, "pidfd_getfd": 438, "pidfd_send_signal": 424, "io_uring_setup": 425,
            "io_uring_enter": 426, "io_uring_register": 427, "unshare": 272, "setns": 308, "bpf": 321,
            "perf_event_open": 298, "userfaultfd": 323, "keyctl": 250, "add_key": 248, "request_key": 249,
        },
    ),
    "aarch64": (
        0xC00000B7,
        {"seccomp": 277, "clone": 220, "clone3": 435, "tgkill": 131},
        {
            "socket": 198, "socketpair": 199, "execve": 221, "execveat": 281, "kill": 129, "tkill": 130,
            "ptrace": 117, "process_vm_readv": 270, "process_vm_writev": 271, "pidfd_open": 434,
            "pidfd_getfd": 438, "pidfd_send_signal": 424, "io_uring_setup": 425, "io_uring_enter": 426,
            "io_uring_register": 427, "unshare": 97, "setns": 268, "bpf": 280, "perf_event_open": 241,
            "userfaultfd": 282, "keyctl": 219, "add_key": 217, "request_key": 218,
        },
    ),
}  # fmt: skip

# Landlock (linux/landlock.h): the same syscall numbers on every architecture.
_CREATE_RULESET, _RESTRICT_SELF, _VERSION_FLAG = 444, 446, 1
_FS_ABI1 = (1 << 13) - 1
"""execute, write_file, read_file, read_dir, remove_dir/file, make_char/dir/reg/sock/fifo/block/sym."""
_FS_LATER = {2: 1 << 13, 3: 1 << 14, 5: 1 << 15}
"""refer (ABI 2), truncate (ABI 3), ioctl_dev (ABI 5)."""
_NO_NEW_PRIVS = 38

_libc = ctypes.CDLL(None, use_errno=True)
_libc.syscall.restype = ctypes.c_long


def confine(memory_bytes: int, cpu_seconds: int) -> Confinement:
    """Take this process's rights away, for good (see the module's contract); which layers held."""
    threads = len(os.listdir("/proc/self/task"))
    if threads != 1:
        raise ConfinementError(f"the process has {threads} threads; it must have one to be confined")
    resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
    resource.setrlimit(resource.RLIMIT_CPU, (cpu_seconds, cpu_seconds))
    resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))  # a write past a file's end fails (EFBIG)
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    if _libc.prctl(_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
        raise ConfinementError(f"prctl(PR_SET_NO_NEW_PRIVS) failed: {os.strerror(ctypes.get_errno())}")
    abi = _landlock()
    _seccomp()
    return Confinement(landlock_abi=abi, seccomp=True)


def _landlock() -> int:
    abi = _libc.syscall(_CREATE_RULESET, None, ctypes.c_size_t(0), ctypes.c_uint32(_VERSION_FLAG))
    if abi < 1:
        return 0
    fs = _FS_ABI1 + sum(bit for version, bit in _FS_LATER.items() if abi >= version)
    # handled_access_fs, handled_access_net (ABI 4: bind, connect), scoped (ABI 6: abstract sockets,
    # signals); the struct is passed only as long as the kernel knows it. No rule is added: everything
    # handled is denied everywhere.
    fields = [fs] + ([0b11] if abi >= 4 else []) + ([0b11] if abi >= 6 else [])
    attr = (ctypes.c_uint64 * len(fields))(*fields)
    ruleset = _libc.syscall(_CREATE_RULESET, ctypes.byref(attr), ctypes.c_size_t(ctypes.sizeof(attr)), 0)
    if ruleset < 0:
        return 0
    try:
        if _libc.syscall(_RESTRICT_SELF, ruleset, 0) != 0:
            return 0
    finally:
        os.close(ruleset)
    return abi


class _Filter(ctypes.Structure):
    _fields_ = [
        ("code", ctypes.c_ushort),
        ("jt", ctypes.c_ubyte),
        ("jf", ctypes.c_ubyte),
        ("k", ctypes.c_uint32),
    ]


class _Program(ctypes.Structure):
    _fields_ = [("len", ctypes.c_ushort), ("filter", ctypes.POINTER(_Filter))]


def filter_program(machine: str | None = None, pid: int | None = None) -> list[tuple[int, int, int, int]]:
    """The seccomp program (code, jt, jf, k per instruction) for `machine` (this one's by default),
    allowing tgkill to `pid` (this process) alone."""
    machine = machine or platform.machine()
    if machine not in _ARCHS:
        raise ConfinementError(f"no seccomp filter is written for the {machine} architecture")
    audit, calls, denied = _ARCHS[machine]
    own = os.getpid() if pid is None else pid
    errno_of = {n: _ENOSYS if n == calls["clone3"] else _EPERM for n in [*denied.values(), calls["clone3"]]}
    program = [
        (_LD_W_ABS, 0, 0, 4),  # the architecture
        (_JEQ_K, 1, 0, audit),
        (_RET_K, 0, 0, _KILL_PROCESS),
        (_LD_W_ABS, 0, 0, 0),  # the call's number
    ]
    if machine == "x86_64":  # the x32 entry: the same numbers with a high bit, past the filter otherwise
        program += [(_JGE_K, 0, 1, _X32_BIT), (_RET_K, 0, 0, _KILL_PROCESS)]
    for number, error in errno_of.items():
        program += [(_JEQ_K, 0, 1, number), (_RET_K, 0, 0, _ERRNO | error)]
    # clone: allowed for a thread (CLONE_THREAD in its first argument), refused for a process.
    program += [
        (_JEQ_K, 0, 4, calls["clone"]),
        (_LD_W_ABS, 0, 0, 16),
        (_JSET_K, 0, 1, _CLONE_THREAD),
        (_RET_K, 0, 0, _ALLOW),
        (_RET_K, 0, 0, _ERRNO | _EPERM),
    ]
    # tgkill: to this process alone (raise(), abort()).
    program += [
        (_JEQ_K, 0, 4, calls["tgkill"]),
        (_LD_W_ABS, 0, 0, 16),
        (_JEQ_K, 0, 1, own),
        (_RET_K, 0, 0, _ALLOW),
        (_RET_K, 0, 0, _ERRNO | _EPERM),
        (_RET_K, 0, 0, _ALLOW),
    ]
    return program


def _seccomp() -> None:
    machine = platform.machine()
    program = filter_program(machine)
    filters = (_Filter * len(program))(*[_Filter(*step) for step in program])
    fprog = _Program(len(program), filters)
    # SECCOMP_SET_MODE_FILTER with SECCOMP_FILTER_FLAG_TSYNC: every thread of the process, or none.
    done = _libc.syscall(_ARCHS[machine][1]["seccomp"], 1, 1, ctypes.byref(fprog))
    if done != 0:
        why = os.strerror(ctypes.get_errno()) if done < 0 else f"thread {done} could not take it"
        raise ConfinementError(f"the kernel refused the seccomp filter: {why}")
