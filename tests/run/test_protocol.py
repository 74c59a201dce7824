"""Framed messages between a run and its workers: whole messages, or None at the end."""

from __future__ import annotations

import io

import numpy as np

from rrbench.run.config import Scenario
from rrbench.run.protocol import ScenarioOutcome, ScenarioTask, receive_message, send_message


def test_messages_arrive_whole_and_in_order():
    stream = io.BytesIO()
    task = ScenarioTask(3, "k" * 20, Scenario("m", "t", "position", "potential", "slsqp", 1))
    outcome = ScenarioOutcome(3, {"q": np.arange(4.0)}, {"status": "ok"}, 0.5, "pid 1")
    for message in (("ready", 12), task, ("step", 2, 5), ("done", outcome)):
        send_message(stream, message)
    stream.seek(0)
    assert receive_message(stream) == ("ready", 12)
    assert receive_message(stream, trusted=True) == task  # a worker reading its runner
    assert receive_message(stream) == ("step", 2, 5)
    kind, back = receive_message(stream)
    assert kind == "done" and back.summary == {"status": "ok"} and back.worker == "pid 1"
    np.testing.assert_array_equal(back.steps["q"], np.arange(4.0))
    assert receive_message(stream) is None  # the end of the stream


def test_a_message_cut_short_reads_as_the_end():
    stream = io.BytesIO()
    send_message(stream, ("step", 1, 2))
    whole = stream.getvalue()
    for cut in (3, len(whole) - 1):  # inside the length header, inside the body
        assert receive_message(io.BytesIO(whole[:cut])) is None


class _Payload:
    """An object whose unpickling would call a function of its choice."""

    def __reduce__(self):  # noqa: ANN204
        return (print, ("this ran in the runner",))


def test_what_a_worker_sends_is_read_as_data_only(capsys):
    import pickle

    import pytest

    from rrbench.run.protocol import loads

    outcome = ScenarioOutcome(0, {}, {"status": "ok", "payload": _Payload()}, 0.1)
    for message in (("done", outcome), ("ready", _Payload()), _Payload()):
        stream = io.BytesIO()
        send_message(stream, message)
        stream.seek(0)
        with pytest.raises(pickle.UnpicklingError, match="is not data"):
            receive_message(stream)
    assert capsys.readouterr().out == ""  # nothing ran
    # what the protocol sends is data: arrays, numbers, strings, its records
    record = ScenarioOutcome(1, {"q": np.ones((2, 3))}, {"status": "ok", "x": 1.5}, 0.2)
    back = loads(pickle.dumps(("done", record), protocol=pickle.HIGHEST_PROTOCOL))[1]
    np.testing.assert_array_equal(back.steps["q"], np.ones((2, 3)))
    assert back.summary == {"status": "ok", "x": 1.5}
