"""A Linux guest with a real SocketCAN ``vcan0``, for the hardware-in-the-loop tests.

This machine's kernel has no CAN. Debian's kernel (``linux-image-amd64``, vcan as a module)
boots under ``qemu-system-x86_64`` with software emulation in a few seconds. The guest's
initramfs is busybox plus the virtio, 9p and CAN modules; it mounts the host's root read-only
over 9p (``cache=loose``: the guest keeps what it has read, so the second process importing
numpy reads nothing again; the host's files must not change during a run), chroots into it (so
the guest runs the host's Python and our virtual environment), creates ``vcan0`` and runs one
shell script from a second, writable 9p share of the job folder, mounted over that same folder's
path, so paths are the same inside and out. See DESIGN.md,
"Real SocketCAN here, in a guest".

What it needs, and how it gets it: ``qemu-system-x86_64`` and ``busybox`` (Debian packages
``qemu-system-x86``, ``busybox-static``, installed by ``.ci/run``), and a Debian kernel image,
fetched with ``apt-get download`` and unpacked into a cache folder on first use (root only).
:func:`unavailable_reason` says why a guest cannot be had here, for a clear skip.

Imports nothing of ours; used by tests only.
"""

from __future__ import annotations

import gzip
import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

CACHE = Path(os.environ.get("UKWIAL_HIL_CACHE", "/var/tmp/ukwial-hil"))
"""Where the unpacked kernel and the built initramfs are kept between runs."""

MODULES = ("drivers/virtio/virtio_ring", "drivers/virtio/virtio",
           "drivers/virtio/virtio_pci_modern_dev", "drivers/virtio/virtio_pci_legacy_dev",
           "drivers/virtio/virtio_pci", "net/9p/9pnet",
           "net/9p/9pnet_virtio", "fs/netfs/netfs", "fs/fscache/fscache", "fs/9p/9p",
           "net/can/can", "net/can/can-raw", "drivers/net/can/dev/can-dev",
           "drivers/net/can/vcan")
"""Kernel modules the guest loads, in dependency order (paths under ``kernel/``, no ``.ko``)."""

INIT = r"""#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
for m in $(cat /modules.list); do insmod /modules/$m.ko || echo "insmod $m failed"; done
mkdir -p /host
mount -t 9p -o trans=virtio,version=9p2000.L,ro,cache=loose,msize=524288 hostroot /host
mount -t proc proc /host/proc
mount -t sysfs sys /host/sys
mount -t devtmpfs dev /host/dev
job=$(sed -n 's/.*ukwial_job=\([^ ]*\).*/\1/p' /proc/cmdline)
mount -t 9p -o trans=virtio,version=9p2000.L job "/host$job"
ip link set lo up
ip link add dev vcan0 type vcan && ip link set up vcan0
echo "guest: vcan0 up, running job in $job"
chroot /host /usr/bin/env TMPDIR="$job" /bin/sh -c "cd $job && sh ./run.sh" \
    > "/host$job/output.txt" 2>&1
echo $? > "/host$job/rc"
sync
poweroff -f
"""


def _run(args: list[str], **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(args, check=True, capture_output=True, text=True, **kwargs)


def unavailable_reason() -> str | None:
    """Why a guest cannot be booted here (None when it can)."""
    for tool in ("qemu-system-x86_64", "busybox"):
        if shutil.which(tool) is None:
            return f"{tool} not installed (Debian packages qemu-system-x86, busybox-static)"
    if _kernel_dir() is None and (os.geteuid() != 0 or shutil.which("apt-get") is None):
        return "no cached Debian kernel and no root apt-get to fetch one"
    return None


def _kernel_dir() -> Path | None:
    found = sorted(CACHE.glob("kernel/boot/vmlinuz-*"))
    return found[-1].parent.parent if found else None


def _fetch_kernel() -> Path:
    """Download Debian's current amd64 kernel package and unpack it into the cache."""
    depends = _run(["apt-cache", "depends", "linux-image-amd64"]).stdout
    package = next(line.split(":", 1)[1].strip() for line in depends.splitlines()
                   if line.strip().startswith("Depends:") and "linux-image-" in line)
    download = Path(tempfile.mkdtemp(prefix="ukwial-kernel-"))
    os.chmod(download, 0o777)
    try:
        _run(["apt-get", "download", package], cwd=download)
        deb = next(download.glob("*.deb"))
        staging = CACHE / "kernel.partial"
        shutil.rmtree(staging, ignore_errors=True)
        _run(["dpkg-deb", "-x", str(deb), str(staging)])
        staging.rename(CACHE / "kernel")
    finally:
        shutil.rmtree(download, ignore_errors=True)
    return CACHE / "kernel"


@dataclass(frozen=True)
class GuestImage:
    """A kernel and an initramfs that boot to a ``vcan0`` and run one job."""

    kernel: Path
    initrd: Path

    @classmethod
    def prepare(cls) -> GuestImage:
        """Fetch the kernel if needed and build the initramfs (both cached)."""
        CACHE.mkdir(parents=True, exist_ok=True)
        kernel_dir = _kernel_dir() or _fetch_kernel()
        vmlinuz = sorted((kernel_dir / "boot").glob("vmlinuz-*"))[-1]
        release = vmlinuz.name.removeprefix("vmlinuz-")
        recipe = hashlib.sha256((INIT + "\n".join(MODULES)).encode()).hexdigest()[:12]
        initrd = CACHE / f"initrd-{release}-{recipe}.cpio.gz"
        if not initrd.exists():
            cls._build_initrd(kernel_dir / "lib" / "modules" / release / "kernel", initrd)
        return cls(kernel=vmlinuz, initrd=initrd)

    @staticmethod
    def _build_initrd(modules: Path, out: Path) -> None:
        with tempfile.TemporaryDirectory(prefix="ukwial-initrd-") as tmp:
            root = Path(tmp)
            for folder in ("bin", "proc", "sys", "dev", "modules"):
                (root / folder).mkdir()
            shutil.copy2(shutil.which("busybox") or "/bin/busybox", root / "bin" / "busybox")
            names = []
            for module in MODULES:
                name = Path(module).name
                shutil.copy2(modules / f"{module}.ko", root / "modules" / f"{name}.ko")
                names.append(name)
            (root / "modules.list").write_text("\n".join(names) + "\n")
            (root / "init").write_text(INIT)
            (root / "init").chmod(0o755)
            files = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
            archive = subprocess.run(["busybox", "cpio", "-o", "-H", "newc"], cwd=root,
                                     input=("\n".join(files) + "\n").encode(),
                                     capture_output=True, check=True).stdout
            partial = out.with_suffix(".partial")
            partial.write_bytes(gzip.compress(archive))
            partial.rename(out)


@dataclass(frozen=True)
class GuestRun:
    """What one guest run left: the job's exit code and output, and the console log."""

    returncode: int
    output: str
    console: str


def run_in_guest(image: GuestImage, script: str, folder: Path,
                 timeout_s: float = 300.0) -> GuestRun:
    """Boot the guest, run ``script`` (sh) in the host root chroot with ``vcan0`` up, power off.

    ``folder`` is the script's working directory and ``TMPDIR``, writable, at the same path in
    the guest: files the script writes there stay for the caller. The rest of the host's root
    is read-only in the guest.
    """
    folder = folder.resolve()
    if any(c.isspace() for c in str(folder)):
        raise ValueError(f"guest job folder must have no spaces in its path: {folder}")
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "run.sh").write_text(script)
    console = subprocess.run(
        ["qemu-system-x86_64", "-accel", "tcg", "-cpu", "max", "-m", "1024", "-smp", "1",
         "-nographic", "-no-reboot", "-nic", "none", "-kernel", str(image.kernel), "-initrd",
         str(image.initrd), "-append", f"console=ttyS0 quiet panic=-1 ukwial_job={folder}",
         "-virtfs", "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,"
                    "multidevs=remap",
         "-virtfs", f"local,path={folder},mount_tag=job,security_model=none,multidevs=remap"],
        capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
    rc_file = folder / "rc"
    output_file = folder / "output.txt"
    return GuestRun(
        returncode=int(rc_file.read_text().strip()) if rc_file.exists() else -1,
        output=output_file.read_text() if output_file.exists() else "",
        console=console.stdout + console.stderr,
    )
