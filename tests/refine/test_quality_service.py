"""The ``refine/quality`` query over a real router: same numbers as the library, typed errors."""
from __future__ import annotations

import msgpack
import numpy as np
import pytest

from schemas import codec, keys
from schemas.errors import ErrorCode, ErrorReply, RemoteError
from schemas.quality import QualityReply, QualityRequest
from services.common.client import call
from services.refine.quality import evaluate_batch

KEY = keys.QUALITY.key("demo")


def rectangle() -> np.ndarray:
    silhouette = np.zeros((120, 160), np.uint8)
    silhouette[40:80, 60:100] = 255
    return silhouette


def request(**changes) -> QualityRequest:
    fields = dict(silhouette=rectangle(), poses_px=np.array([[80.0, 60.0, 0.0], [80.0, 60.0, 0.6], [10.0, 10.0, 0.0]]),
                  open_width_px=60.0, finger_width_px=12.0, n_lines=6)
    return QualityRequest(**(fields | changes))


def test_reply_equals_the_library(refine, session):
    req = request(with_lines=True)
    reply = call(session, KEY, req, QualityReply)
    direct = evaluate_batch(req.silhouette, req.poses_px, req.open_width_px, req.finger_width_px, req.n_lines)
    np.testing.assert_array_equal(reply.score, direct.score)
    np.testing.assert_array_equal(reply.features, direct.features)
    np.testing.assert_array_equal(reply.contact, direct.contact)
    assert reply.score[0] > 0.9  # centred on a rectangle
    assert reply.missing[2] and reply.score[2] == 0  # far from the object
    assert reply.normal.shape == (3, 2, 6, 2)


def test_lines_only_on_request(refine, session):
    reply = call(session, KEY, request(), QualityReply)
    assert reply.grasp_point_px is None and reply.contact is None and reply.normal is None


def send_raw(session, body: dict) -> RemoteError | QualityReply:
    payload = msgpack.packb({"schema": "hitl.QualityRequest", "version": 1, "body": body}, use_bin_type=True)
    reply = list(session.get(KEY, payload=payload, timeout=10))[0]
    if reply.ok is not None:
        return codec.decode(reply.ok.payload.to_bytes(), QualityReply)
    return RemoteError(codec.decode(reply.err.payload.to_bytes(), ErrorReply))


def wire_body(req: QualityRequest) -> dict:
    return msgpack.unpackb(codec.encode(req))["body"]


@pytest.mark.parametrize("change, needle", [
    (lambda b: b.update(silhouette={"dtype": "uint8", "shape": [4, 4], "data": bytes(16)}), "no object pixel"),
    (lambda b: b.update(silhouette={"dtype": "uint8", "shape": [2, 2], "data": bytes([0, 1, 2, 0])}), "binary"),
    (lambda b: b.update(poses_px={"dtype": "float64", "shape": [1, 3],
                                  "data": np.array([[500.0, 10, 0]]).tobytes()}), "inside the image"),
    (lambda b: b.update(poses_px={"dtype": "float64", "shape": [1, 3],
                                  "data": np.array([[np.nan, 10, 0]]).tobytes()}), "non-finite"),
    (lambda b: b.update(open_width_px=0.0), "open_width_px"),
    (lambda b: b.update(finger_width_px=-3.0), "finger_width_px"),
    (lambda b: b.update(n_lines=13), "n_lines"),
    (lambda b: b.update(n_lines=0), "n_lines"),
])
def test_bad_input_gets_bad_request_and_the_service_keeps_serving(refine, session, change, needle):
    body = wire_body(request())
    change(body)
    outcome = send_raw(session, body)
    assert isinstance(outcome, RemoteError) and outcome.code == ErrorCode.BAD_REQUEST
    assert needle in outcome.message
    assert call(session, KEY, request(), QualityReply).score[0] > 0.9
