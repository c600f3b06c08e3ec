"""The per-client sign-in state (woundview.ui.session), without viser: who is signed in on which client, the
first account's PIN typed twice, the bounded sign-in queue, who may do what, and the audit rows as whom."""

from __future__ import annotations

import threading
from types import SimpleNamespace

from woundview.records import Actor
from woundview.ui.session import SIGNIN_QUEUE, ClientSessions


class FakeRecords:
    """The part of AppRecords the sign-in uses: accounts, sign_in, the audit log."""

    def __init__(self, accounts: dict[str, tuple[str, str]] | None = None) -> None:
        self.accounts = dict(accounts or {})  # name → (pin, role)
        self.logged: list[tuple[str, Actor, dict]] = []

    def has_operators(self) -> bool:
        return bool(self.accounts)

    def sign_in(self, name: str, pin: str, origin: str):
        if not self.accounts:  # the first sign-in creates the first account (an admin)
            self.accounts[name] = (pin, "admin")
        if self.accounts.get(name, ("", ""))[0] != pin:
            return None, "Wrong name or PIN."
        return Actor(name, self.accounts[name][1], origin), f"Signed in as {name}."

    def log(self, action: str, actor: Actor, *, wound_id=None, **detail) -> None:
        self.logged.append((action, actor, {"wound_id": wound_id, **detail}))


def sessions(records=None, **controller) -> ClientSessions:
    c = SimpleNamespace(**{"records": records, "wound_id": None, "result": None, "capture": None, **controller})
    return ClientSessions(c, origin=lambda cid: f"10.0.0.{cid}")


def test_each_client_signs_in_for_itself():
    r = FakeRecords({"nurse1": ("1234", "operator"), "dr": ("9999", "viewer")})
    s = sessions(r)
    assert s.open_dialog(1) is None and s.open_dialog(2) is None
    assert s.open_dialog(1) == ""  # a second press opens no second dialog and says nothing
    out = s.check(1, "nurse1", "1234", "10.0.0.1", first=False, first_pin=[])
    assert out.kind == "signed_in" and out.actor.username == "nurse1" and out.message == "Signed in as nurse1."
    assert s.actor_of(1).username == "nurse1" and s.actor_of(2) is None  # client 2 is not signed in by 1's PIN
    assert 1 not in s.dialogs and 2 in s.dialogs and not s.busy
    wrong = s.check(2, "dr", "0000", "10.0.0.2", first=False, first_pin=[])
    assert wrong.kind == "refused" and wrong.message == "Wrong name or PIN." and s.actor_of(2) is None
    assert 2 in s.dialogs  # the dialog stays open for another try
    s.forget(1)
    assert s.actor_of(1) is None


def test_a_sign_in_of_a_client_that_left_signs_nobody_in():
    s = sessions(FakeRecords({"nurse1": ("1234", "operator")}))
    assert s.open_dialog(3) is None
    s.forget(3)  # the page closed while the PIN was checked
    out = s.check(3, "nurse1", "1234", "o", first=False, first_pin=[])
    assert out.kind == "gone" and s.actor_of(3) is None


def test_the_first_accounts_pin_is_typed_twice():
    r = FakeRecords()
    s = sessions(r)
    assert s.open_dialog(1) is None and s.first_account()
    first_pin: list[str] = []
    once = s.check(1, "admin", "2468", "o", first=True, first_pin=first_pin)
    assert once.kind == "step" and once.confirm and once.message == "Type the same PIN again to confirm it."
    assert not r.accounts  # nothing made yet
    differs = s.check(1, "admin", "1357", "o", first=True, first_pin=first_pin)
    assert differs.kind == "step" and not differs.confirm and differs.message.startswith("The two PINs differ")
    assert s.check(1, "admin", "2468", "o", first=True, first_pin=first_pin).kind == "step"
    done = s.check(1, "admin", "2468", "o", first=True, first_pin=first_pin)
    assert done.kind == "signed_in" and done.actor.role == "admin" and r.accounts == {"admin": ("2468", "admin")}
    empty = sessions(FakeRecords()).check(1, "admin", "", "o", first=True, first_pin=[])
    assert empty.kind == "step" and empty.message == "Type a PIN first."


def test_sign_ins_are_queued_one_per_client_and_a_few_per_server():
    s = sessions(FakeRecords({"nurse1": ("1234", "operator")}))
    release = threading.Event()
    started = threading.Semaphore(0)

    def slow(cid: int):
        def job() -> None:
            started.release()
            release.wait(10)
            s.check(cid, "nurse1", "1234", "o", first=False, first_pin=[])

        return job

    for cid in range(SIGNIN_QUEUE):
        s.open_dialog(cid)
        assert s.submit(cid, slow(cid)) == "queued"
    assert s.submit(0, slow(0)) == "already"  # a second press of the same client queues nothing
    assert s.submit(99, slow(99)) == "full"  # the server's queue is full: try again in a moment
    assert len(s.busy) == SIGNIN_QUEUE
    release.set()
    for _ in range(SIGNIN_QUEUE):
        assert started.acquire(timeout=10)
    s._pool.shutdown(wait=True)
    assert not s.busy and {s.actor_of(cid).username for cid in range(SIGNIN_QUEUE)} == {"nurse1"}


def test_who_may_do_what():
    r = FakeRecords()
    s = sessions(r)
    g = s.gate(1, "export")
    assert g.next == "refuse" and g.message == "Sign in (Session tab) to export."
    s.actors[1] = Actor("dr", "viewer", "o")
    g = s.gate(1, "export")
    assert g.next == "refuse" and g.message == "The account dr (viewer) may not export."
    g = s.gate(1, "see a wound's history", write=False)  # looking is a viewer account's right
    assert g.next == "go" and g.actor.username == "dr"
    s.actors[2] = Actor("nurse1", "operator", "o")
    assert s.gate(2, "export").actor.username == "nurse1"
    # without a records store there is nobody to sign in: everything goes, as nobody
    free = sessions(None)
    assert free.gate(1, "export").next == "go" and free.gate(1, "export").actor is None
    assert free.open_dialog(1) == "There is no records store to sign in to."


def test_save_asks_for_a_sign_in_first_and_refuses_a_viewer_account():
    s = sessions(FakeRecords())
    assert s.save_gate(1).message == "Nothing to save: capture first."
    s.c.result, s.c.capture = object(), object()
    assert s.save_gate(1).next == "sign_in"
    s.actors[1] = Actor("dr", "viewer", "o")
    g = s.save_gate(1)
    assert g.next == "refuse" and g.message == "The account dr (viewer) may not save results."
    s.actors[1] = Actor("nurse1", "clinician", "o")
    assert s.save_gate(1).next == "go"
    assert sessions(None, result=object(), capture=object()).save_gate(1).next == "go"  # no store: the dialog


def test_audit_rows_name_the_signed_in_operator_or_the_link():
    r = FakeRecords()
    s = sessions(r)
    s.c.wound_id = 42
    s.audit(7, "capture_start")
    s.actors[8] = Actor("nurse1", "operator", "10.0.0.8")
    s.audit(8, "show_version", version=2)
    (a1, who1, d1), (a2, who2, d2) = r.logged
    assert a1 == "capture_start" and who1 == Actor("operator link (client 7)", "operator", "10.0.0.7")
    assert d1 == {"wound_id": 42}
    assert a2 == "show_version" and who2.username == "nurse1" and d2 == {"wound_id": 42, "version": 2}
    sessions(None).audit(7, "capture_start")  # no store: nothing to write, nothing fails


def test_the_shared_sign_in_line_never_names_who_is_signed_in():
    from woundview.ui.presentation import sign_in_text

    assert sign_in_text(False) == "No records store: results are saved as session folders."
    with_store = sign_in_text(True)
    assert (
        with_store.startswith("Signing in unlocks saving results") and "Each device signs in for itself." in with_store
    )
