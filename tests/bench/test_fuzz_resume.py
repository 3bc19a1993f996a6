"""``make fuzz --resume`` (bench/fuzz.py): a key's run cut short and resumed sends exactly the
inputs that one uninterrupted run sends, and ends with the same counts. The queryable here is the
test's own recorder on a real router, so that what was sent can be compared byte for byte."""
from __future__ import annotations

import hashlib
import threading

import zenoh

from bench import fuzz
from schemas import codec, keys
from schemas.errors import ErrorCode, ErrorReply

N = 40


def record_inputs(session: zenoh.Session, prior: dict | None, monkeypatch) -> tuple[list[str], dict, list[dict]]:
    """Fuzz vision/objects with N inputs; what reached the key (hashes), the result, the progress."""
    sent: list[str] = []
    lock = threading.Lock()
    refusal = codec.encode(ErrorReply(code=ErrorCode.BAD_REQUEST, message="recorded"))

    def on_query(query: zenoh.Query) -> None:
        with lock:
            sent.append(hashlib.sha1(query.payload.to_bytes() if query.payload else b"").hexdigest())
        query.reply_err(refusal)

    progress: list[dict] = []
    monkeypatch.setattr(fuzz, "PROGRESS_EVERY", 10)
    queryable = session.declare_queryable(keys.VISION_OBJECTS.key(keys.DEFAULT_ROBOT), on_query)
    arm = fuzz.ArmWatch(session)
    try:
        result = fuzz.fuzz_key(session, arm, keys.VISION_OBJECTS, N, 0, lambda: True, prior, progress.append)
    finally:
        arm.close()
        queryable.undeclare()
    return sent, result, progress


def test_a_resumed_run_sends_the_remaining_inputs_of_one_run_and_counts_as_one(session, monkeypatch):
    straight, whole, progress = record_inputs(session, None, monkeypatch)
    assert len(straight) == N and whole["inputs"] == N and whole["outcomes"] == {"bad_request": N}
    assert [p["inputs"] for p in progress] == [10, 20, 30, 40]

    cut = progress[2]                                   # as written when the run stopped after 30
    rest, resumed, _ = record_inputs(session, cut, monkeypatch)
    assert rest == straight[30:], "the resumed run must send the inputs the straight run sent after the 30th"
    assert resumed["inputs"] == N and resumed["outcomes"] == whole["outcomes"]
    # What hypothesis made from the schema before the space ran out (a small one: vision/objects's).
    assert resumed["schema_driven"] == whole["schema_driven"] and 0 < whole["schema_driven"] <= N // 2
