"""The controller's saving and reopening: every version of a result saved as one visit of the records store (or,
without one, as a session folder), the saved results listed and one reopened with its versions in the app's order
(:class:`Saving`, a part of :class:`woundview.ui.controller.AppController`, tested through it)."""

from __future__ import annotations

import datetime
import json
import logging
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import InputError, WoundviewError
from ..records.identifiers import check_identifier, identifier_problem
from .state import Reply, ResultVersion

log = logging.getLogger(__name__)


def app_order(rows: list) -> list[int]:
    """The indices of a stored visit's versions (``rows[i][0]`` each, in the store's order) in the app's
    numbering: those the app saved by their ``app_version`` (when these are 1 to k, each once), then any
    other (a correction made in the records store afterwards) in the store's order; else the store's order.

    The app saves the shown version last (the visit's current), so the store's order differs from the
    app's whenever a version other than the newest was shown; reopened, each version keeps its number."""
    nums = [r[0].get("app_version") for r in rows]
    app = [i for i, n in enumerate(nums) if isinstance(n, int) and not isinstance(n, bool)]
    if sorted(nums[i] for i in app) != list(range(1, len(app) + 1)):
        return list(range(len(rows)))
    return sorted(app, key=lambda i: nums[i]) + [i for i in range(len(rows)) if i not in app]


def private_dir(path: Path) -> None:
    """``path`` made (if need be) with the records store's folder mode: it holds wound photos."""
    from ..records import perms

    try:
        path.mkdir(parents=True, exist_ok=True)
        perms.apply_to_new(path, is_dir=True)
    except OSError as exc:
        log.warning("%s: %s", path, exc)


class Saving:
    """Saving and reopening results (a part of :class:`~woundview.ui.controller.AppController`)."""

    # -- sessions ---------------------------------------------------------------------------------
    @staticmethod
    def check_identifier(what: str, value: str) -> str:
        """The identifier rule of the store (:mod:`woundview.records.identifiers`): one rule everywhere."""
        return check_identifier(what, value)

    @staticmethod
    def identifier_hint(value: str) -> str:
        """The inline hint under an identifier field as it is typed: "" when ``value`` will be accepted."""
        problem = identifier_problem(value)
        return "" if problem is None or not (value or "").strip() else problem

    def save(self, patient_id: str, wound_id: str, actor: Any = None) -> Reply:
        """Save every version of the current result (the caller has confirmed): into the records store as one
        visit, or without a store as a session folder."""
        try:
            patient = self.check_identifier("patient identifier", patient_id)
            wound = self.check_identifier("wound identifier", wound_id)
        except InputError as exc:
            return Reply(False, str(exc))
        with self._lock:
            if not self.versions or self.stage != "result":
                return Reply(False, "There is no finished result to save.")
            versions = list(self.versions)
            current = self.current
        if self.records is not None:
            if actor is None:
                return Reply(False, "Sign in (Session tab) before saving.")
            # saved before (or reopened) under the same identifiers: the same visit, only what is new is added
            again = self.saved_visit is not None and self.session_ids == (patient, wound)
            stored = self.stored_versions if again else 0
            try:
                wid, visit = self.records.save(
                    versions,
                    current,
                    patient,
                    wound,
                    self.capture,
                    actor,
                    device=self.device,
                    source=self.source_label,
                    visit_id=self.saved_visit if again else None,
                    stored=stored,
                )
            except (OSError, WoundviewError) as exc:
                log.exception("save into the records store failed")
                return Reply(False, f"Could not save: {exc}")
            self.saved_visit, self.wound_id = visit, wid
            self.stored_versions = len(versions)
            self.saved_dir = Path(f"visit {visit}")
            self.session_ids = (patient, wound)
            log.info("saved visit %d of wound %d", visit, wid)
            self._emit("sessions")
            shown = versions[current]
            what = (
                f"Saved {len(versions) - stored} new version(s)"
                if stored and len(versions) > stored
                else "Saved"
                if not stored
                else "Saved the shown version as the current one"
            )
            return Reply(
                True,
                f"{what} for patient {patient}, wound {wound} (visit {visit}); current: version "
                f"{shown.number} — {shown.label}.",
            )
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        final = self.data_dir / "sessions" / patient / wound / stamp
        tmp = final.with_name(final.name + ".tmp")
        try:
            if tmp.exists():
                shutil.rmtree(tmp)
            tmp.mkdir(parents=True)
            rows = []
            for v in versions:
                folder = f"v{v.number}"
                v.result.write(tmp / folder)
                rows.append(
                    {
                        "version": v.number,
                        "label": v.label,
                        "created": v.created,
                        "processing_s": None if v.processing_s is None else round(v.processing_s, 3),
                        "folder": folder,
                    }
                )
            if self.capture is not None:
                from ..sources.folder import write_capture_folder

                write_capture_folder(self.capture, tmp / "capture", masks=False)
            meta = {
                "schema": "woundview/session/1",
                "patient_id": patient,
                "wound_id": wound,
                "saved_at": datetime.datetime.now().isoformat(timespec="seconds"),
                "source": self.source_label,
                "shown_version": current + 1,
                "versions": rows,
                "software": self.about.get("version", ""),
            }
            from ..io import write_json

            write_json(tmp / "session.json", meta)
            tmp.rename(final)
        except (OSError, WoundviewError) as exc:
            return Reply(False, f"Could not save: {exc}")
        self.saved_dir = final
        self.session_ids = (patient, wound)
        log.info("session saved to %s", final)
        self._emit("sessions")
        return Reply(True, f"Saved {len(versions)} version(s) for patient {patient}, wound {wound}.")

    def saved_sessions(self) -> list[dict]:
        """Earlier results, newest first: ``{"label", "key", …}`` (key: a visit id, or a session folder)."""
        if self.records is not None:
            try:
                return [{"label": r.label, "key": r.visit_id, "wound_id": r.wound_id} for r in self.records.visits()]
            except WoundviewError as exc:
                log.error("could not list the stored visits: %s", exc)
                return []
        root = self.data_dir / "sessions"
        out = []
        if not root.is_dir():
            return out
        for f in sorted(root.glob("*/*/*/session.json"), reverse=True):
            try:
                meta = json.loads(f.read_text())
            except (OSError, json.JSONDecodeError):
                continue
            meta["path"] = meta["key"] = str(f.parent)
            meta["label"] = f"{meta.get('patient_id')} / {meta.get('wound_id')} — {meta.get('saved_at')}"
            out.append(meta)
        return out

    def reopen_saved(self, key: str | Path | int) -> Reply:
        if self.load_fn is None:
            return Reply(False, "Reopening is not available with this pipeline.")
        if self.records is not None and isinstance(key, int):
            return self.reopen_visit(key, self.load_fn)
        return self.reopen(key, self.load_fn)

    def reopen_visit(self, visit_id: int, loader: Callable[[Path], Any]) -> Reply:
        """Show a stored visit's versions again (copied out of the store, each file checked)."""
        work = self.data_dir / "work" / f"visit-{visit_id}"
        private_dir(self.data_dir / "work")
        try:
            rows = self.records.version_folders(visit_id, work)
            if not rows:
                return Reply(False, f"Visit {visit_id} holds no measurement.")
            loaded = []
            for row, folder in rows:
                res = loader(folder)
                loaded.append((row, self.records.app_label(row), res, self.view_fn(res)))
            cur_row = self.records.store.current_measurement(visit_id)
            current_id = None if cur_row is None else cur_row["id"]
            wid = self.records.wound_of_visit(visit_id)
            visit = self.records.store.visit(visit_id)
            w = self.records.store.wound(wid)
            patient = self.records.store.patient(w["patient_id"])["pseudonym"]
        except (OSError, KeyError, WoundviewError) as exc:
            return Reply(False, f"Could not reopen visit {visit_id}: {exc}")
        with self._lock:
            if self.busy:
                return Reply(False, "A capture is running; reopen when it has finished.")
            order = app_order(loaded)
            self.pending = None
            self.versions = [
                ResultVersion(
                    i + 1, label, res, view, str(row.get("created_at", "")), None, store_version=row.get("version")
                )
                for i, (row, label, res, view) in enumerate(loaded[j] for j in order)
            ]
            # the visit's current version, as the store records it (explicitly, since schema 3)
            cur = next((j for j, (row, *_rest) in enumerate(loaded) if row.get("id") == current_id), len(loaded) - 1)
            self.current = order.index(cur)
            self.stored_versions = len(loaded)
            self.correction_note = ""
            self.stage = "result"
            self.capture = None
            self.saved_dir = Path(f"visit {visit_id}")
            self.saved_visit, self.wound_id = visit_id, wid
            self.session_ids = (patient, w["label"])
            when = visit["visited_at"].strftime("%Y-%m-%d %H:%M") if visit.get("visited_at") else ""
            # the status line is everyone's (viewers and connections that have not signed in): no identifiers
            # there; the one who reopened is told which patient and wound in their own reply
            self.message = f"Reopened: a saved visit of {when}."
        self._emit("stage")
        self._emit("result")
        return Reply(True, f"Reopened: patient {patient}, wound {w['label']}, {when}.")

    def reopen(self, path: str | Path, loader: Callable[[Path], Any]) -> Reply:
        """Show a saved session's versions again (``loader(version_folder) -> result``)."""
        p = Path(path)
        try:
            meta = json.loads((p / "session.json").read_text())
            loaded = []
            for row in meta["versions"]:
                res = loader(p / row["folder"])
                loaded.append((row, res, self.view_fn(res)))
        except (OSError, KeyError, json.JSONDecodeError, WoundviewError) as exc:
            return Reply(False, f"Could not reopen {p.name}: {exc}")
        with self._lock:
            if self.busy:
                return Reply(False, "A capture is running; reopen when it has finished.")
            self.pending = None
            self.versions = [
                ResultVersion(r["version"], r["label"], res, view, r["created"], r["processing_s"])
                for r, res, view in loaded
            ]
            self.current = min(max(int(meta.get("shown_version", 1)) - 1, 0), len(self.versions) - 1)
            self.correction_note = ""
            self.stage = "result"
            self.capture = None
            self.saved_dir = p
            self.session_ids = (meta["patient_id"], meta["wound_id"])
            self.message = f"Reopened: patient {meta['patient_id']}, wound {meta['wound_id']}, {meta['saved_at']}."
        self._emit("stage")
        self._emit("result")
        return Reply(True, self.message)
