"""Who else on the computer may read the records store: nobody, or one named group — whatever the umask.

The data folder holds patients' wound photos, meshes and the database (which
names them).  With the usual umask 022 they came out world-readable (0755
folders, 0644 files): every local account could read them.  Here:

* private (the default): folders 0700, files 0600;
* shared (``--shared-group GROUP``, several stations on one shared folder):
  folders 2750 (setgid, so new files take the group), files 0640, group GROUP —
  readable by that group, never by others.  A data folder whose mode is
  setgid with group access is taken as shared on a later start without the
  option, so ``woundview users …`` on a shared store keeps it shared.

:func:`secure_tree` runs when a store opens: it fixes what this user owns
(and says so), and refuses only what it cannot fix (another user's file that
others may read).  New files are made with these modes directly
(:func:`file_mode`, :func:`dir_mode`), not through the umask.
"""

from __future__ import annotations

import logging
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)

PRIVATE_DIR, PRIVATE_FILE = 0o700, 0o600
SHARED_DIR, SHARED_FILE = 0o2750, 0o640

_state = {"shared_gid": None}  # the gid of the store opened last in this process (None: private)


@dataclass
class PermissionReport:
    fixed: list[str] = field(default_factory=list)
    group: str | None = None

    def summary(self) -> str:
        return f"{len(self.fixed)} path(s) made {'group-readable only' if self.group else 'private'}"


def dir_mode() -> int:
    return SHARED_DIR if _state["shared_gid"] is not None else PRIVATE_DIR


def file_mode() -> int:
    return SHARED_FILE if _state["shared_gid"] is not None else PRIVATE_FILE


def apply_to_new(path: Path, *, is_dir: bool) -> None:
    """Give a path this process just made the store's mode (and group)."""
    if os.name != "posix":
        return
    gid = _state["shared_gid"]
    try:
        if gid is not None and os.stat(path).st_gid != gid:
            os.chown(path, -1, gid)
        os.chmod(path, dir_mode() if is_dir else file_mode())
    except OSError as exc:
        log.warning("%s: could not set its permissions (%s)", path, exc)


def _gid_of(group: str) -> int:
    import grp

    from ..errors import StoreError

    try:
        return grp.getgrnam(group).gr_gid
    except KeyError:
        try:
            return grp.getgrgid(int(group)).gr_gid
        except (KeyError, ValueError):
            raise StoreError(f"--shared-group {group}: no such group on this computer") from None


def secure_tree(data_dir: Path, shared_group: str | None = None) -> PermissionReport:
    """Make ``data_dir`` and everything in it private (or readable by ``shared_group`` only).

    Raises :class:`~woundview.records.store.StoreError` for a path others may read that this user cannot
    change (owned by someone else), naming it and what to do."""
    from ..errors import StoreError

    report = PermissionReport()
    if os.name != "posix":  # Windows: the per-user data folder's ACLs apply
        return report
    data_dir = Path(data_dir)
    gid = None
    if shared_group is not None:
        gid = _gid_of(shared_group)
        report.group = shared_group
    else:
        st = os.stat(data_dir)
        if st.st_mode & stat.S_ISGID and st.st_mode & stat.S_IRWXG:  # set up shared before: stay shared
            gid = st.st_gid
            import grp

            try:
                report.group = grp.getgrgid(gid).gr_name
            except KeyError:
                report.group = str(gid)
    _state["shared_gid"] = gid
    uid = os.getuid()
    want_dir, want_file = (SHARED_DIR, SHARED_FILE) if gid is not None else (PRIVATE_DIR, PRIVATE_FILE)
    cannot = []

    def fix(p: Path, is_dir: bool) -> None:
        try:
            st = os.lstat(p)
        except FileNotFoundError:
            return
        if stat.S_ISLNK(st.st_mode):
            return  # never follow a link out of the store
        want = want_dir if is_dir else want_file
        mode = stat.S_IMODE(st.st_mode)
        wrong_group = gid is not None and st.st_gid != gid
        if mode == want and not wrong_group:
            return
        if st.st_uid != uid:
            if mode & 0o007 or (gid is None and mode & 0o070):
                cannot.append(f"{p} (owner uid {st.st_uid}, mode {mode:o})")
            return
        try:
            if wrong_group:
                os.chown(p, -1, gid)
            os.chmod(p, want)
        except OSError as exc:
            cannot.append(f"{p} ({exc.strerror or exc})")
            return
        if mode & ~want & 0o777 or wrong_group:  # it was open to more than it should be
            report.fixed.append(str(p))

    fix(data_dir, True)
    for dirpath, dirnames, filenames in os.walk(data_dir):
        for d in dirnames:
            fix(Path(dirpath) / d, True)
        for f in filenames:
            p = Path(dirpath) / f
            if p.is_socket():
                continue  # the control socket is made user-only by its owner
            fix(p, False)
    if cannot:
        raise StoreError(
            f"{data_dir}: {len(cannot)} path(s) other users may read and this user cannot make "
            f"private: {', '.join(cannot[:5])}{' …' if len(cannot) > 5 else ''}; have their owner "
            f"run `chmod -R go-rwx {data_dir}` (or start with --shared-group GROUP)"
        )
    if report.fixed:
        log.warning(
            "records store %s: %s (they were readable by other users of this computer)", data_dir, report.summary()
        )
    return report
