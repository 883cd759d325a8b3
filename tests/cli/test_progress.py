"""Progress where stderr is not a terminal: plain lines at a steady interval, on a fake clock."""

import io

from cfkit.cli.common import progress


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_items_print_a_line_each_interval_and_one_when_done():
    stream, clock = io.StringIO(), FakeClock()
    with progress(interval_s=10.0, stream=stream, clock=clock) as bar:
        task = bar.add_task("labelling recordings", total=None)
        for t, done in ((1.0, 1), (9.9, 2), (10.0, 2), (15.0, 3), (20.0, 4)):
            clock.now = 100.0 + t
            bar.update(task, completed=done, total=4)
    assert stream.getvalue().splitlines() == [
        "labelling recordings: 2/4, 0.2/s, ETA 0:00:10",  # at 10 s; not at 1 s or 9.9 s
        "labelling recordings: 4/4, 0.2/s, done in 0:00:20",  # complete before the next interval
    ]


def test_a_unit_names_what_is_counted():
    stream, clock = io.StringIO(), FakeClock()
    with progress(stream=stream, clock=clock) as bar:
        task = bar.add_task("generating 2 sequences", total=40, unit="frames")
        clock.now += 16.0
        bar.update(task, completed=40)
    assert stream.getvalue() == "generating 2 sequences: 40/40 frames, 2.5 frames/s, done in 0:00:16\n"


def test_a_task_shorter_than_the_interval_prints_nothing():
    # As a terminal's bar leaves nothing behind: an error that follows it stays the only line on stderr.
    stream, clock = io.StringIO(), FakeClock()
    with progress(interval_s=10.0, stream=stream, clock=clock) as bar:
        task = bar.add_task("labelling recordings", total=4)
        for done in range(1, 5):
            clock.now += 2.0
            bar.update(task, completed=done)
        clock.now += 30.0
        bar.update(task, completed=4)  # finished already: no line later either
    assert stream.getvalue() == ""


def test_training_lines_carry_the_epoch_losses_and_an_eta():
    stream, clock = io.StringIO(), FakeClock()
    with progress(figures=True, interval_s=5.0, stream=stream, clock=clock) as bar:
        task = bar.add_task("ledp epoch 1/4", total=4, figures="")
        for step in range(1, 9):  # two batches an epoch, 3 s each: a line every other batch
            clock.now = 100.0 + 3.0 * step
            epoch = (step + 1) // 2
            bar.update(task, completed=step / 2, description=f"ledp epoch {epoch}/4",
                       figures=f"task {1e-3 / step:.2e} pretext {0.1 * step:.3f} 120 samples/s")
    assert stream.getvalue().splitlines() == [
        "ledp epoch 1/4: task 5.00e-04 pretext 0.200 120 samples/s, 25%, ETA 0:00:18",
        "ledp epoch 2/4: task 2.50e-04 pretext 0.400 120 samples/s, 50%, ETA 0:00:12",
        "ledp epoch 3/4: task 1.67e-04 pretext 0.600 120 samples/s, 75%, ETA 0:00:06",
        "ledp epoch 4/4: task 1.25e-04 pretext 0.800 120 samples/s, 100%, done in 0:00:24",
    ]


def test_a_terminal_gets_the_bar():
    from rich.progress import Progress

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    assert isinstance(progress(stream=Terminal()), Progress)
