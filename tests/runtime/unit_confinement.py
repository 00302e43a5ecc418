"""Run a command under what systemd/trackd.service confines the daemon to, without systemd.

    python tests/runtime/unit_confinement.py CMD...     (as root, on x86-64 Linux >= 6.3)

- ``ProcSubset=pid`` with ``ProtectProc=invisible``: a private mount namespace (``unshare``) with
  /proc mounted again as ``subset=pid,hidepid=invisible``;
- ``UMask=0027``;
- ``MemoryDenyWriteExecute=yes``: ``prctl(PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN)``, the kernel's
  own form of the rule (no mapping may be writable and executable, or become executable);
- ``SystemCallFilter=~@resources`` with ``SystemCallErrorNumber=EPERM``: a seccomp filter that
  answers EPERM to the syscalls of systemd 252's @resources set.

Not reproduced: the rest of the unit (ProtectSystem=, the device ACL, the IP filter,
MemoryMax=/TasksMax=, which need a cgroup); ``systemd-analyze verify/security`` check those.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import struct
import subprocess
import sys

PR_SET_NO_NEW_PRIVS = 38
PR_SET_SECCOMP = 22
SECCOMP_MODE_FILTER = 2
PR_SET_MDWE = 65
PR_MDWE_REFUSE_EXEC_GAIN = 1
AUDIT_ARCH_X86_64 = 0xC000003E
#: systemd 252's @resources on x86-64: ioprio_set mbind migrate_pages move_pages
#: sched_setaffinity sched_setattr sched_setparam sched_setscheduler set_mempolicy
#: set_mempolicy_home_node setpriority setrlimit.
RESOURCES_X86_64 = (251, 237, 256, 279, 203, 314, 142, 144, 238, 450, 141, 160)
EPERM = 1


def available() -> str | None:
    """Why the confinement cannot be applied here, or None."""
    if sys.platform != "linux" or os.uname().machine != "x86_64":
        return "needs x86-64 Linux"
    if os.geteuid() != 0:
        return "mounting a private /proc needs root"
    if shutil.which("unshare") is None:
        return "needs unshare (util-linux)"
    probe = subprocess.run([sys.executable, __file__, "--probe"], check=False, capture_output=True, text=True, timeout=60)
    return None if probe.returncode == 0 else f"cannot confine here: {probe.stderr.strip()[-200:]}"


def _filter() -> bytes:
    def stmt(code: int, k: int) -> bytes:
        return struct.pack("HBBI", code, 0, 0, k)

    def jump(code: int, k: int, jt: int, jf: int) -> bytes:
        return struct.pack("HBBI", code, jt, jf, k)

    ld_w_abs, jeq_k, ret_k = 0x20, 0x15, 0x06
    prog = [stmt(ld_w_abs, 4), jump(jeq_k, AUDIT_ARCH_X86_64, 1, 0), stmt(ret_k, 0x80000000),  # kill: another arch
            stmt(ld_w_abs, 0)]
    for nr in RESOURCES_X86_64:
        prog += [jump(jeq_k, nr, 0, 1), stmt(ret_k, 0x00050000 | EPERM)]
    prog.append(stmt(ret_k, 0x7FFF0000))  # allow
    return b"".join(prog)


def confine_and_exec(argv: list[str]) -> None:
    """In this process: MDWE and the seccomp filter, then exec ``argv`` (it inherits both)."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    if libc.prctl(PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_MDWE)")
    code = _filter()
    buf = ctypes.create_string_buffer(code, len(code))
    fprog = struct.pack("HxxxxxxQ", len(code) // 8, ctypes.addressof(buf))
    fbuf = ctypes.create_string_buffer(fprog, len(fprog))
    if libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_NO_NEW_PRIVS)")
    if libc.prctl(PR_SET_SECCOMP, SECCOMP_MODE_FILTER, ctypes.addressof(fbuf), 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_SECCOMP)")
    os.umask(0o027)
    os.execvp(argv[0], argv)


def command(argv: list[str]) -> list[str]:
    """``argv`` as the unit would run it: a new mount namespace, /proc remounted, then confined."""
    inner = ("mount -t proc -o subset=pid,hidepid=invisible proc /proc && "
             f'exec "{sys.executable}" "{os.path.abspath(__file__)}" --exec "$@"')
    return ["unshare", "--mount", "--propagation", "private", "sh", "-c", inner, "sh", *argv]


if __name__ == "__main__":
    if sys.argv[1:2] == ["--probe"]:  # can this machine apply it? exec a trivial child under it
        os.execvp("unshare", command([sys.executable, "-c", "import os; assert not os.path.exists('/proc/sys')"]))
    elif sys.argv[1:2] == ["--exec"]:
        confine_and_exec(sys.argv[2:])
    else:
        os.execvp("unshare", command(sys.argv[1:]))
