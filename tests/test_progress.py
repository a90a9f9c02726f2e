import io
import time

from egohmr_jax import progress


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _redraws(stream, steps=40, pause=0.01):
    for _ in progress.bar(range(steps), file=stream):
        time.sleep(pause)
    return stream.getvalue().count("\r")


def test_a_log_file_gets_few_redraws_and_a_terminal_many():
    assert _redraws(io.StringIO()) <= 3  # first draw, last draw, close
    assert _redraws(_Terminal()) >= 3


def test_interval_outside_a_terminal_and_explicit_choices_win():
    assert progress.bar(range(3), file=io.StringIO()).mininterval == progress.LOG_INTERVAL_S
    assert progress.bar(range(3), file=_Terminal()).mininterval < 1
    assert progress.bar(range(3), file=io.StringIO(), mininterval=2.0).mininterval == 2.0
