"""The franky-sim shared-memory record (rcm_drake.hardware.franka_sim.SimRecord): a
reader waits out a writer descheduled mid-write, and a writer that never finishes gives
one clear error. Needs no optional extra (plain shared memory)."""
import threading
import time

import numpy as np
import pytest

from rcm_drake.hardware.franka_sim import SimRecord

TRUTH = {key: np.full(3, float(i)) for i, key in enumerate(SimRecord.TRUTH)}


@pytest.fixture
def record():
    r = SimRecord()
    yield r
    r.close()


def test_a_reader_gets_the_whole_write_of_a_writer_descheduled_mid_write(record):
    record.write(7, np.arange(6.0), TRUTH)
    assert record.read()[0] == 7
    # the writer is "descheduled" between the odd and the even sequence number
    record.array[0] += 1.0
    record.array[record.slices["message_id"]] = 8
    record.array[record.slices["ft_wrench_S"]] = -np.arange(6.0)

    def finish():
        time.sleep(0.02)
        record.array[0] += 1.0

    writer = threading.Thread(target=finish)
    writer.start()
    mid, ft, truth = record.read(timeout_s=2.0)
    writer.join()
    assert mid == 8 and np.array_equal(ft, -np.arange(6.0))  # the new write, whole
    assert all(np.array_equal(truth[k], TRUTH[k]) for k in SimRecord.TRUTH)


def test_a_writer_stuck_mid_write_gives_one_clear_error(record):
    record.write(1, np.zeros(6), TRUTH)
    record.array[0] += 1.0  # odd: a write in progress that never ends
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match=r"no consistent read in 0.05 s \(the writer is stuck mid-write\)"):
        record.read(timeout_s=0.05)
    assert 0.05 <= time.monotonic() - t0 < 1.0
