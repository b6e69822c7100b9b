#!/usr/bin/env python3
"""Run a pytest selection against real SocketCAN (vcan0 + vcan1, CAN FD).

This script owns the "real SocketCAN" lane. It picks one of two ways to get vcan:

* **native**: the running kernel has CAN (an AF_CAN socket opens). Existing vcan0/vcan1
  are reused; missing ones are created with ``mtu 72`` (CAN FD) when we are root.
* **vm**: the kernel has no CAN (the project's build machines: AF_CAN fails with errno
  97). A stock Debian kernel is booted under QEMU software emulation with virtme-ng,
  sharing the host's root file system read-only, so the same interpreter and the same
  repository run inside. The guest loads ``vcan``, creates vcan0/vcan1 (mtu 72), runs
  ``python3 -m pytest <selection>`` in the repository and writes its exit status to a
  file in a directory shared read-write with the host; that status is what this script
  returns.

Usage::

    python3 tools/vcan_run.py [runner options] [--] [pytest args...]

Runner options must come before the pytest arguments (or end with ``--``); with no
pytest arguments the selection is ``tests/vcan``. Pytest runs from the repository root,
so relative paths are relative to it. The tests see ``HIL_VCAN_REQUIRED=1`` (missing
interfaces are then an error, not a skip), ``HIL_VCAN_MODE=native|vm`` and
``HIL_VCAN_OUT`` (a directory the tests may write to that survives the VM).

Exit status: the tests' status (pytest's 0-5) when they ran, otherwise one of the
``EXIT_*`` codes below, each printed with the reason.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import glob
import os
import re
import shlex
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

# Exit codes for "could not run the tests" (pytest itself uses 0-5).
EXIT_NEED_ROOT = 20  # something must be installed or created and we are not root
EXIT_NO_QEMU = 21  # qemu-system-x86_64 missing and cannot be installed
EXIT_NO_KERNEL = 22  # no readable /boot/vmlinuz-* with a vcan module
EXIT_NO_VNG = 23  # virtme-ng (vng) missing and cannot be installed
EXIT_INSTALL_FAILED = 24  # apt-get or pip failed
EXIT_VM_FAILED = 25  # the VM ended without writing the tests' status
EXIT_GUEST_SETUP_FAILED = 26  # modprobe vcan / ip link failed inside the VM
EXIT_NATIVE_SETUP_FAILED = 27  # native mode forced but vcan0/vcan1 cannot be provided
EXIT_TIMEOUT = 28  # the VM (or native run) exceeded --timeout and was killed
EXIT_USAGE = 29  # bad runner options

CHANNELS = ("vcan0", "vcan1")
CANFD_MTU = 72
ARPHRD_CAN = 280
APT_PACKAGES = ("qemu-system-x86", "linux-image-amd64", "busybox-static")
# The virtme-ng version this lane was measured with; override to try another.
VNG_PIP_SPEC = os.environ.get("HIL_VCAN_VNG_SPEC", "virtme-ng==1.42")
DEFAULT_SELECTION = ("tests/vcan",)
REPO_ROOT = Path(__file__).resolve().parent.parent

_OWN_FLAGS = {
    "--no-install",
    "--install-only",
    "--kvm",
    "--keep",
    "--plain-vm",
    "--plugins",
    "-h",
    "--help",
}
_OWN_VALUE_OPTIONS = {"--mode", "--kernel", "--memory", "--cpus", "--timeout", "--rwdir"}


class CannotRunError(Exception):
    """The lane cannot run here; carries the exit code and the reason."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


@dataclass
class Timings:
    """Wall times of the phases, in seconds (None when the phase did not happen)."""

    install_s: float | None = None
    vm_total_s: float | None = None
    guest_boot_s: float | None = None
    guest_tests_s: float | None = None
    total_s: float | None = None
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        parts = []
        for name, value in (
            ("install", self.install_s),
            ("vm (boot+tests+shutdown)", self.vm_total_s),
            ("guest boot (uptime at script start)", self.guest_boot_s),
            ("guest pytest", self.guest_tests_s),
            ("total", self.total_s),
        ):
            if value is not None:
                parts.append(f"{name} {value:.1f} s")
        return "times: " + (", ".join(parts) if parts else "none")


def say(message: str) -> None:
    """Print a runner message (distinguishable from the tests' own output)."""
    print(f"vcan_run: {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- arguments


def split_argv(argv: list[str]) -> tuple[list[str], list[str]]:
    """Split argv into (runner options, pytest args).

    Runner options are a leading run of known options; ``--`` ends them explicitly.
    """
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--":
            return argv[:i], argv[i + 1 :]
        name = arg.split("=", 1)[0]
        if arg in _OWN_FLAGS:
            i += 1
        elif name in _OWN_VALUE_OPTIONS:
            i += 1 if "=" in arg else 2
        else:
            break
    return argv[:i], argv[i:]


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """Parse the runner's options; return them and the pytest arguments."""
    own, pytest_args = split_argv(argv)
    parser = argparse.ArgumentParser(
        prog="tools/vcan_run.py",
        description="Run pytest against real SocketCAN (native vcan, or a QEMU VM).",
        epilog="Everything after the runner options (or after --) goes to pytest; "
        "default selection: tests/vcan.",
    )
    parser.add_argument(
        "--mode",
        choices=("auto", "native", "vm"),
        default="auto",
        help="native needs a kernel with CAN; vm boots a Debian kernel under QEMU "
        "(default: auto = native when the kernel has CAN and vcan0/vcan1 can be had)",
    )
    parser.add_argument(
        "--no-install", action="store_true", help="never run apt-get or pip install"
    )
    parser.add_argument(
        "--install-only",
        action="store_true",
        help="install the VM tools (apt + pip) and exit (used to time the install)",
    )
    parser.add_argument(
        "--kernel",
        help="kernel image for the VM (default: newest /boot/vmlinuz-* that has a vcan module)",
    )
    parser.add_argument("--memory", default="2G", help="guest memory (default 2G)")
    parser.add_argument("--cpus", default="2", help="guest CPUs (default 2)")
    parser.add_argument(
        "--kvm",
        action="store_true",
        help="use KVM (default off: on the project's machines a KVM guest hangs at boot)",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=1200.0,
        help="kill the run after this many seconds (default 1200)",
    )
    parser.add_argument(
        "--rwdir",
        help="directory shared read-write with the guest and exported as HIL_VCAN_OUT "
        "(default: a temporary directory, removed afterwards unless --keep)",
    )
    parser.add_argument("--keep", action="store_true", help="keep the temporary rwdir")
    parser.add_argument(
        "--plain-vm",
        action="store_true",
        help="VM: boot as the plain virtme-ng recipe does (no cached 9p mount for the "
        "interpreter and repo, no blacklist of unused kernel modules)",
    )
    parser.add_argument(
        "--plugins",
        action="store_true",
        help="VM: let pytest autoload third-party plugins (off by default: slow in the guest)",
    )
    try:
        args = parser.parse_args(own)
    except SystemExit as exc:  # argparse exits 2 on error, 0 on --help
        raise SystemExit(EXIT_USAGE if exc.code else 0) from None
    return args, pytest_args or list(DEFAULT_SELECTION)


# --------------------------------------------------------------------------- native


def kernel_has_can() -> tuple[bool, str]:
    """Whether the running kernel offers AF_CAN raw sockets (and why not)."""
    if not hasattr(socket, "AF_CAN"):
        return False, "this Python has no socket.AF_CAN (not Linux?)"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        if exc.errno == errno.EAFNOSUPPORT:
            return False, "the running kernel has no CAN (AF_CAN: errno 97, EAFNOSUPPORT)"
        return False, f"AF_CAN socket failed: {exc}"
    sock.close()
    return True, "the running kernel has CAN"


def _iface_state(name: str) -> tuple[bool, int | None, bool]:
    """(exists as a CAN interface, mtu, up) of a network interface, from sysfs."""
    base = Path("/sys/class/net") / name
    if not base.exists():
        return False, None, False
    if int((base / "type").read_text()) != ARPHRD_CAN:
        return False, None, False
    mtu = int((base / "mtu").read_text())
    up = bool(int((base / "flags").read_text(), 16) & 0x1)
    return True, mtu, up


def _run_checked(cmd: list[str]) -> None:
    say("+ " + shlex.join(cmd))
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise CannotRunError(
            EXIT_NATIVE_SETUP_FAILED,
            f"`{shlex.join(cmd)}` failed (exit {proc.returncode}): {proc.stderr.strip()}",
        )


def native_setup() -> None:
    """Provide vcan0/vcan1 up with mtu 72 natively, reusing existing ones.

    Raises:
        CannotRunError: when an interface is missing or wrong and we may not change it.
    """
    is_root = os.geteuid() == 0
    loaded = False
    for name in CHANNELS:
        exists, mtu, up = _iface_state(name)
        if exists and mtu == CANFD_MTU and up:
            say(f"reusing {name} (mtu {mtu}, up)")
            continue
        if not is_root:
            state = f"mtu {mtu}, {'up' if up else 'down'}" if exists else "missing"
            raise CannotRunError(
                EXIT_NEED_ROOT,
                f"{name} is {state} and creating/changing it needs root; run "
                f"`sudo sh tools/vcan_setup.sh` once, then run this again",
            )
        if not exists:
            if not loaded and not Path("/sys/module/vcan").exists():
                _run_checked(["modprobe", "vcan"])
                loaded = True
            _run_checked(["ip", "link", "add", "dev", name, "type", "vcan"])
        elif up:
            # vcan refuses an MTU change while the interface is up (EBUSY).
            _run_checked(["ip", "link", "set", "dev", name, "down"])
        _run_checked(["ip", "link", "set", "dev", name, "mtu", str(CANFD_MTU)])
        _run_checked(["ip", "link", "set", "dev", name, "up"])
        say(f"{name} ready (mtu {CANFD_MTU}, up)")


def test_env(mode: str, out_dir: Path) -> dict[str, str]:
    """Environment for the pytest process (native or guest)."""
    env = dict(os.environ)
    env.update(
        HIL_VCAN_REQUIRED="1",
        HIL_VCAN_MODE=mode,
        HIL_VCAN_OUT=str(out_dir),
        PYTHONUNBUFFERED="1",
    )
    return env


def run_native(pytest_args: list[str], out_dir: Path, timeout: float) -> int:
    """Run pytest natively in the repository root; return its exit status."""
    cmd = [sys.executable, "-m", "pytest", *pytest_args]
    say(f"native run in {REPO_ROOT}: " + shlex.join(cmd))
    try:
        return subprocess.run(
            cmd, cwd=REPO_ROOT, env=test_env("native", out_dir), timeout=timeout, check=False
        ).returncode
    except subprocess.TimeoutExpired:
        raise CannotRunError(
            EXIT_TIMEOUT, f"native pytest exceeded --timeout {timeout:.0f} s"
        ) from None


# --------------------------------------------------------------------------- VM tools


def _version_key(text: str) -> list[int]:
    return [int(x) for x in re.findall(r"\d+", text)]


def find_kernel(explicit: str | None) -> Path:
    """The kernel image to boot: explicit, or the newest /boot/vmlinuz-* with vcan.ko.

    Raises:
        CannotRunError: when no usable image exists.
    """
    if explicit:
        path = Path(explicit)
        if not path.is_file():
            raise CannotRunError(EXIT_NO_KERNEL, f"--kernel {explicit}: no such file")
        candidates = [path]
    else:
        candidates = sorted(
            (Path(p) for p in glob.glob("/boot/vmlinuz-*")),
            key=lambda p: _version_key(p.name),
            reverse=True,
        )
        if not candidates:
            raise CannotRunError(
                EXIT_NO_KERNEL,
                "no /boot/vmlinuz-* kernel image (apt-get install linux-image-amd64)",
            )
    problems = []
    for image in candidates:
        version = image.name.removeprefix("vmlinuz-")
        modules = glob.glob(f"/lib/modules/{version}/kernel/drivers/net/can/vcan.ko*")
        if not os.access(image, os.R_OK):
            problems.append(f"{image} is not readable by this user (try as root)")
        elif not modules:
            problems.append(f"{image}: no vcan module under /lib/modules/{version}")
        else:
            return image
    raise CannotRunError(EXIT_NO_KERNEL, "; ".join(problems))


def find_vng() -> str | None:
    """The vng executable of this interpreter's environment, else the one on PATH."""
    beside = Path(sys.executable).parent / "vng"
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    return shutil.which("vng")


def _missing_vm_tools(kernel: str | None) -> list[str]:
    missing = []
    if shutil.which("qemu-system-x86_64") is None:
        missing.append("qemu")
    try:
        find_kernel(kernel)
    except CannotRunError:
        missing.append("kernel")
    if shutil.which("busybox") is None:
        missing.append("busybox")
    if find_vng() is None:
        missing.append("vng")
    return missing


def _timed_run(cmd: list[str], env: dict[str, str] | None = None) -> float:
    say("+ " + shlex.join(cmd))
    start = time.monotonic()
    proc = subprocess.run(cmd, env=env, check=False)
    elapsed = time.monotonic() - start
    if proc.returncode != 0:
        raise CannotRunError(
            EXIT_INSTALL_FAILED, f"`{shlex.join(cmd)}` failed with exit {proc.returncode}"
        )
    say(f"  ({elapsed:.1f} s)")
    return elapsed


def ensure_vm_tools(kernel: str | None, install: bool, timings: Timings) -> None:
    """Make sure qemu, a Debian kernel with vcan, busybox and vng are present.

    Raises:
        CannotRunError: with the specific reason when something is missing and cannot be
            installed.
    """
    missing = _missing_vm_tools(kernel)
    if not missing:
        return
    if kernel and "kernel" in missing:
        find_kernel(kernel)  # an explicit image is not something apt can provide: say why
    apt_missing = [m for m in missing if m in ("qemu", "kernel", "busybox")]
    if not install:
        _raise_missing(missing, "--no-install was given")
    spent = 0.0
    if apt_missing:
        if shutil.which("apt-get") is None:
            _raise_missing(missing, "apt-get is not available to install them")
        if os.geteuid() != 0:
            raise CannotRunError(
                EXIT_NEED_ROOT,
                f"missing {', '.join(apt_missing)}; installing needs root: "
                f"apt-get install -y --no-install-recommends {' '.join(APT_PACKAGES)}",
            )
        # INITRD=No: virtme-ng builds its own initramfs, so the kernel package's hook
        # need not generate one (measured: apt install 65 s with it vs 164 s without,
        # same host load).
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive", INITRD="No")
        spent += _timed_run(["apt-get", "update", "-q"], env)
        spent += _timed_run(
            ["apt-get", "install", "-y", "-q", "--no-install-recommends", *APT_PACKAGES], env
        )
    if "vng" in missing:
        spent += _timed_run([sys.executable, "-m", "pip", "install", "-q", VNG_PIP_SPEC])
    timings.install_s = spent
    still = _missing_vm_tools(kernel)
    if still:
        _raise_missing(still, "still missing after the install")


def _raise_missing(missing: list[str], why: str) -> None:
    if "qemu" in missing:
        raise CannotRunError(EXIT_NO_QEMU, f"qemu-system-x86_64 not found ({why})")
    if "kernel" in missing:
        raise CannotRunError(
            EXIT_NO_KERNEL, f"no readable /boot/vmlinuz-* with a vcan module ({why})"
        )
    if "busybox" in missing:
        raise CannotRunError(EXIT_NO_QEMU, f"busybox not found (virtme-ng needs it) ({why})")
    raise CannotRunError(EXIT_NO_VNG, f"vng (pip package virtme-ng) not found ({why})")


# --------------------------------------------------------------------------- VM run

_GUEST_SCRIPT = """\
#!/bin/sh
# Written by tools/vcan_run.py; runs as init's child inside the virtme-ng guest.
RW={rw}
cut -d' ' -f1 /proc/uptime > "$RW/guest_boot_s"
fail() {{ echo "vcan_run(guest): $*" >&2; echo "$*" > "$RW/setup_failed"; exit 1; }}
{cache_setup}
modprobe vcan || fail "modprobe vcan failed"
for ch in {channels}; do
    ip link add dev "$ch" type vcan || fail "ip link add $ch failed"
    ip link set dev "$ch" mtu {mtu} || fail "ip link set $ch mtu {mtu} failed"
    ip link set dev "$ch" up || fail "ip link set $ch up failed"
done
ip -brief link show type vcan >&2
cd {repo} || fail "cannot cd to {repo}"
# The shared root is read-only: no bytecode or pytest cache writes; caches go to /tmp.
export PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 MPLCONFIGDIR=/tmp/mpl XDG_CACHE_HOME=/tmp
export HIL_VCAN_REQUIRED=1 HIL_VCAN_MODE=vm HIL_VCAN_OUT="$RW"
{plugin_env}
start=$(cut -d' ' -f1 /proc/uptime)
{python} -m pytest -p no:cacheprovider {pytest_args}
rc=$?
end=$(cut -d' ' -f1 /proc/uptime)
echo "$rc $start $end" > "$RW/status.tmp" && mv "$RW/status.tmp" "$RW/status"
exit $rc
"""

# A second 9p export of the host root, mounted with the page cache on (cache=loose):
# virtme-ng mounts the root uncached, so every page fault of the interpreter and every
# stat is a round trip through the emulated virtio device. Binding the interpreter's
# prefix and the repository from the cached mount halves Python's start-up in the guest.
CACHE_TAG = "hostcache"
_CACHE_QEMU_OPTS = (
    f"-fsdev local,id={CACHE_TAG},path=/,security_model=none,readonly=on,multidevs=remap "
    f"-device virtio-9p-pci,fsdev={CACHE_TAG},mount_tag={CACHE_TAG}"
)


# Modules udev would load for QEMU's q35 machine that the tests never use (KVM inside
# the guest, AHCI/CD-ROM, watchdogs, input, crypto accelerators). Loading them over the
# uncached 9p root under emulation costs ~10 s of boot (measured: guest uptime at the
# start of the script 18.7 s with this list, 29.9 s without).
UNUSED_MODULES = (
    "kvm_amd,kvm_intel,kvm,ccp,irqbypass,sr_mod,cdrom,sg,iTCO_wdt,iTCO_vendor_support,"
    "intel_pmc_bxt,i6300esb,lpc_ich,i2c_i801,i2c_smbus,ahci,libahci,libata,scsi_mod,"
    "evdev,psmouse,pcspkr,serio_raw,crct10dif_pclmul,crc32_pclmul,crc32c_intel,"
    "ghash_clmulni_intel,sha512_ssse3,sha256_ssse3,sha1_ssse3,aesni_intel,crypto_simd,cryptd"
)


def cached_roots(rwdir: Path) -> list[Path]:
    """Directories to serve from the cached mount: interpreter prefixes and the repo."""
    candidates = {
        Path(p).resolve() for p in (sys.base_prefix, sys.prefix, REPO_ROOT) if Path(p).is_dir()
    }
    roots = sorted(c for c in candidates if not any(o != c and o in c.parents for o in candidates))
    # Never hide the shared results directory behind a cached (read-only) view.
    return [r for r in roots if r != rwdir and r not in rwdir.parents and r != Path("/")]


def cache_setup_script(roots: list[Path]) -> str:
    """Shell lines that mount the cached export and bind ``roots`` from it."""
    if not roots:
        return ""
    lines = [
        "mkdir -p /run/hostcache",
        f"if mount -t 9p -o trans=virtio,version=9p2000.L,cache=loose,msize=524288,ro "
        f"{CACHE_TAG} /run/hostcache; then",
    ]
    for root in roots:
        q = shlex.quote(str(root))
        lines.append(f"    mount --bind /run/hostcache{q} {q} || fail 'bind {root} failed'")
    lines += [
        "else",
        "    echo 'vcan_run(guest): cached 9p mount failed; using the uncached root' >&2",
        "fi",
    ]
    return "\n".join(lines)


def vng_command(kernel: Path, rwdir: Path, script: Path, args: argparse.Namespace) -> list[str]:
    """The vng command line that boots the guest and runs the script."""
    cmd = [
        find_vng() or "vng",
        "--run",
        str(kernel),
        "--memory",
        args.memory,
        "--cpus",
        args.cpus,
        # Debian 12's qemu ships the old C virtiofsd, which virtme-ng fails to start
        # (it then waits ~4 s and falls back to 9p anyway): ask for 9p directly.
        "--force-9p",
        "--rwdir",
        str(rwdir),
        "--exec",
        f"sh {shlex.quote(str(script))}",
    ]
    if not args.kvm:
        cmd.insert(3, "--disable-kvm")
    if not args.plain_vm:
        cmd.append(f"--qemu-opts={_CACHE_QEMU_OPTS}")  # "=": the value starts with "-"
        cmd.append(f"--append=modprobe.blacklist={UNUSED_MODULES}")
    return cmd


def _stream(proc: subprocess.Popen[bytes]) -> None:
    """Copy the VM's output to our stdout as it comes (line by line)."""
    assert proc.stdout is not None
    out = sys.stdout.buffer
    for line in iter(proc.stdout.readline, b""):
        out.write(line)
        out.flush()


def run_in_vm(
    pytest_args: list[str], rwdir: Path, args: argparse.Namespace, timings: Timings
) -> int:
    """Boot the guest, run pytest there, return the status the guest wrote.

    Raises:
        CannotRunError: when the VM did not produce a status (boot failure, setup failure,
            timeout).
    """
    kernel = find_kernel(args.kernel)
    script = rwdir / "guest.sh"
    script.write_text(
        _GUEST_SCRIPT.format(
            rw=shlex.quote(str(rwdir)),
            channels=" ".join(CHANNELS),
            mtu=CANFD_MTU,
            repo=shlex.quote(str(REPO_ROOT)),
            python=shlex.quote(sys.executable),
            pytest_args=shlex.join(pytest_args),
            cache_setup="" if args.plain_vm else cache_setup_script(cached_roots(rwdir)),
            # Third-party pytest plugins (hypothesis, benchmark, ...) cost tens of
            # seconds to import in the guest; a test that needs one passes -p NAME.
            plugin_env="" if args.plugins else "export PYTEST_DISABLE_PLUGIN_AUTOLOAD=1",
        )
    )
    cmd = vng_command(kernel, rwdir, script, args)
    say(
        f"booting {kernel.name} under {'KVM' if args.kvm else 'QEMU TCG (no KVM)'}: "
        + shlex.join(cmd)
    )
    start = time.monotonic()
    # Our stdout may be a regular file (CI logs): QEMU's file chardev would truncate it,
    # so the guest's output always goes through a pipe that we copy.
    # vng runs its helper `virtme-run` through PATH: put vng's own directory first.
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(cmd[0]).parent), env.get("PATH", "")])
    proc = subprocess.Popen(
        cmd,
        cwd=REPO_ROOT,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    timed_out = threading.Event()

    def _kill() -> None:
        timed_out.set()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, 9)

    timer = threading.Timer(args.timeout, _kill)
    timer.start()
    try:
        _stream(proc)
        vng_rc = proc.wait()
    finally:
        timer.cancel()
    timings.vm_total_s = time.monotonic() - start
    boot_file = rwdir / "guest_boot_s"
    if boot_file.exists():
        timings.guest_boot_s = float(boot_file.read_text().split()[0])
    if timed_out.is_set():
        raise CannotRunError(EXIT_TIMEOUT, f"the VM exceeded --timeout {args.timeout:.0f} s")
    setup_failed = rwdir / "setup_failed"
    if setup_failed.exists():
        raise CannotRunError(
            EXIT_GUEST_SETUP_FAILED, f"guest setup failed: {setup_failed.read_text().strip()}"
        )
    status_file = rwdir / "status"
    if not status_file.exists():
        stage = "pytest did not finish" if boot_file.exists() else "the guest script never ran"
        raise CannotRunError(
            EXIT_VM_FAILED,
            f"the VM ended (vng exit {vng_rc}) without writing the tests' status ({stage})",
        )
    rc_text, t0, t1 = status_file.read_text().split()
    timings.guest_tests_s = float(t1) - float(t0)
    rc = int(rc_text)
    if rc != vng_rc:
        timings.notes.append(f"vng exited {vng_rc} but the guest's pytest status is {rc}")
    return rc


# --------------------------------------------------------------------------- main


def precheck_on_host(pytest_args: list[str]) -> int | None:
    """Collect the selection on the host first (seconds, not a VM boot).

    Returns:
        pytest's status when collection already decides the outcome (usage error,
        collection error, nothing selected), else None.
    """
    cmd = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider"]
    proc = subprocess.run(
        [*cmd, *pytest_args], cwd=REPO_ROOT, capture_output=True, text=True, check=False
    )
    if proc.returncode == 0:
        return None
    sys.stdout.write(proc.stdout)
    sys.stderr.write(proc.stderr)
    say(f"pytest collection on the host failed (exit {proc.returncode}): not booting the VM")
    return proc.returncode


def choose_mode(args: argparse.Namespace) -> str:
    """Decide native vs vm, preparing native interfaces when native is chosen."""
    if args.mode == "vm":
        return "vm"
    has_can, why = kernel_has_can()
    if not has_can:
        if args.mode == "native":
            raise CannotRunError(EXIT_NATIVE_SETUP_FAILED, f"--mode native: {why}")
        say(f"{why}: running in a VM")
        return "vm"
    try:
        native_setup()
    except CannotRunError as exc:
        if args.mode == "native":
            raise
        say(f"native vcan not available ({exc.reason}): running in a VM")
        return "vm"
    return "native"


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (see the module docstring)."""
    start = time.monotonic()
    args, pytest_args = parse_args(sys.argv[1:] if argv is None else argv)
    timings = Timings()
    rc: int
    try:
        if args.install_only:
            ensure_vm_tools(args.kernel, install=True, timings=timings)
            say(
                "VM tools present: "
                + ", ".join(
                    [
                        shutil.which("qemu-system-x86_64") or "?",
                        str(find_kernel(args.kernel)),
                        find_vng() or "?",
                    ]
                )
            )
            rc = 0
        else:
            mode = choose_mode(args)
            if args.rwdir:
                rwdir = Path(args.rwdir).resolve()
                rwdir.mkdir(parents=True, exist_ok=True)
                for stale in ("status", "setup_failed", "guest_boot_s"):
                    (rwdir / stale).unlink(missing_ok=True)
            else:
                rwdir = Path(tempfile.mkdtemp(prefix="vcan_run_"))
            try:
                if mode == "native":
                    rc = run_native(pytest_args, rwdir, args.timeout)
                else:
                    pre = precheck_on_host(pytest_args)
                    if pre is not None:
                        rc = pre
                    else:
                        ensure_vm_tools(args.kernel, install=not args.no_install, timings=timings)
                        rc = run_in_vm(pytest_args, rwdir, args, timings)
            finally:
                if not args.rwdir and not args.keep:
                    shutil.rmtree(rwdir, ignore_errors=True)
                elif args.keep:
                    say(f"kept {rwdir}")
    except CannotRunError as exc:
        say(f"cannot run: {exc.reason} (exit {exc.code})")
        rc = exc.code
    timings.total_s = time.monotonic() - start
    for note in timings.notes:
        say(note)
    say(timings.summary())
    say(f"exit {rc}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
