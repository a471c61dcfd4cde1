"""A disk that fills up during a run: a real size-limited tmpfs where one may be mounted, else injected.

`run_until_full(root, fill)` records a simulated run into `root/s` through the run facade and
calls `fill()` a fifth into it; it returns what the parent test asserts on. Where the test may
mount (root, or unprivileged user namespaces), `mount_and_run` runs this file under
`unshare -rm` on a fresh tmpfs, fills it with a file of zeros as another process would, and
copies the session out before the namespace (and the tmpfs) goes. Elsewhere (most CI runners)
`InjectedDisk` makes every write into `root` see a disk of the capacity it was given: a write
past it is cut short and the next one fails with ENOSPC, as the kernel does.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


class InjectedDisk:
    """os.write and os.posix_fallocate on files under `root` as if `root` were a disk of `capacity` bytes."""

    def __init__(self, root: Path, capacity: int | None = None) -> None:
        self.root = str(root.resolve())
        self.capacity = capacity
        self._write = os.write
        self._fallocate = os.posix_fallocate

    def used(self) -> int:
        total = 0
        for folder, _, files in os.walk(self.root):
            for name in files:
                with contextlib.suppress(FileNotFoundError):
                    total += os.lstat(os.path.join(folder, name)).st_size
        return total

    def fill(self) -> None:
        """From now on the disk is full: what is written now has no room, what is deleted frees some."""
        self.capacity = self.used()

    def _ours(self, fd: int) -> bool:
        try:
            return os.readlink(f"/proc/self/fd/{fd}").startswith(self.root + os.sep)
        except OSError:
            return False

    def write(self, fd: int, data: Any) -> int:
        if self.capacity is None or not self._ours(fd):
            return self._write(fd, data)
        free = self.capacity - self.used()
        if free <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._write(fd, memoryview(data)[:free])

    def posix_fallocate(self, fd: int, offset: int, length: int) -> None:
        if self.capacity is not None and self._ours(fd) and self.used() + length > self.capacity:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._fallocate(fd, offset, length)

    def __enter__(self) -> InjectedDisk:
        os.write = self.write  # type: ignore[assignment]
        os.posix_fallocate = self.posix_fallocate  # type: ignore[assignment]
        return self

    def __exit__(self, *exc: object) -> None:
        os.write = self._write  # type: ignore[assignment]
        os.posix_fallocate = self._fallocate  # type: ignore[assignment]


def fill_with_zeros(root: Path) -> None:
    """What another process filling the disk does: write until the file system says it is full."""
    block = bytes(64 * 1024)
    fd = os.open(root / "filler", os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        while True:
            os.write(fd, block)
    except OSError as exc:
        if exc.errno != errno.ENOSPC:
            raise
        with_room = True
        while with_room:  # the last few bytes, so that not even a line fits
            try:
                os.write(fd, b"\0" * 512)
            except OSError:
                with_room = False
    finally:
        os.close(fd)


def run_until_full(root: Path, fill: Callable[[], None]) -> dict[str, Any]:
    """A simulated 7.9 s lap of a circle recorded into root/s; the disk fills a fifth into it."""
    from labtool.capture.rig import RigSpec
    from labtool.capture.run import LabRun, RunRequest
    from labtool.kinematics.profiles import load_profile
    from labtool.planning.choice import phase_plans
    from labtool.session.events import Progress

    profile = load_profile("khepera2")
    plans = [phase_plans(profile, path="circle", duration=7.9, validation=0.0, shape={"radius": 0.1})[0]]
    rig = RigSpec(seed=1, image_size=(640, 480), realtime=False)
    request = RunRequest(plans=plans, profile=profile, rig=rig, component="test", out=root / "s")
    done: list[float] = []

    def on(event: object) -> None:
        if isinstance(event, Progress) and event.phase_fraction > 0.2 and not done:
            done.append(event.t)
            fill()

    with LabRun(request) as lab:
        lab.subscribe(on)
        outcome = lab.run()
    sim = lab.rig.sim
    sim_clock = lab.rig.clock
    sim_clock.sleep(1.0)
    return {
        "status": outcome.status,
        "reason": outcome.reason,
        "exit_code": outcome.exit_code,
        "filled_at": done[0] if done else None,
        "last_command": sim.robot.received()[-1],
        "wheel_speeds": list(sim.robot.truth().wheel_speeds),
    }


def run_video_until_full(
    root: Path, *, headroom: int, free_space: Callable[[], int] | None = None
) -> dict[str, Any]:
    """A simulated 1 s generic path recorded with its video into root/s, on a disk the video alone fills:
    the video must stop `headroom` short of full, and the run go on."""
    from labtool.capture.rig import RigSpec
    from labtool.capture.run import LabRun, RunRequest
    from labtool.kinematics.profiles import load_profile
    from labtool.planning.choice import phase_plans

    profile = load_profile("khepera2")
    plans = [phase_plans(profile, path="generic", duration=1.0, validation=0.0, seed=2)[0]]
    video: dict[str, Any] = {"headroom": headroom}
    if free_space is not None:
        video["free_space"] = free_space
    request = RunRequest(
        plans=plans,
        profile=profile,
        rig=RigSpec(seed=1, image_size=(640, 480)),
        component="test",
        out=root / "s",
        record_video="huffyuv",
        video=video,
    )
    with LabRun(request) as lab:
        outcome = lab.run()
    return {"status": outcome.status, "reason": outcome.reason, "exit_code": outcome.exit_code}


def can_mount_tmpfs() -> bool:
    """Whether `unshare -rm` and a tmpfs mount work here (root, or unprivileged user namespaces)."""
    if shutil.which("unshare") is None:
        return False
    try:
        probe = subprocess.run(
            [
                "unshare",
                "-rm",
                "sh",
                "-c",
                "d=$(mktemp -d) && mount -t tmpfs -o size=64k tmpfs $d && umount $d",
            ],
            capture_output=True,
            timeout=20,
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return probe.returncode == 0


def mount_and_run(out: Path, size: str = "8m", mode: str = "fill") -> dict[str, Any]:
    """This file under `unshare -rm` on a fresh tmpfs of `size`; the session is copied to `out`/s.

    `mode` "fill": another process fills the disk during the run (`run_until_full`); "video": the
    run's own video does (`run_video_until_full`, 2 MiB of headroom)."""
    mnt = out / "mnt"
    mnt.mkdir()
    script = (
        f'mount -t tmpfs -o size={size} tmpfs "{mnt}" && '
        f'exec "{sys.executable}" "{__file__}" "{mnt}" "{out}" {mode}'
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE.parent), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(
        ["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True, timeout=120, env=env
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    mnt, out = Path(sys.argv[1]), Path(sys.argv[2])
    if sys.argv[3:] == ["video"]:
        result = run_video_until_full(mnt, headroom=2 * 1024 * 1024)
    else:
        result = run_until_full(mnt, lambda: fill_with_zeros(mnt))
    result["filesystem"] = "tmpfs"
    shutil.copytree(mnt / "s", out / "s", symlinks=True)
    print(json.dumps(result))
