"""One progress signature, progress(done, total, message): lines for logs, a tqdm bar for terminals."""

import io

from dipfit.progress import bar, for_terminal, lines


def test_lines_print_done_of_total_and_notes_alone():
    stream = io.StringIO()
    report = lines(stream)
    report(1, 12, "step 0.10 Hz: ok")
    report(0, 0, "0.15 Hz: Ipopt iteration 20")
    assert stream.getvalue().splitlines() == ["[1/12] step 0.10 Hz: ok", "0.15 Hz: Ipopt iteration 20"]


def test_the_bar_counts_prints_each_finished_unit_and_estimates_the_time_left(capsys):
    stream = io.StringIO()  # the bar's terminal; the finished units' lines go to stdout
    with bar("fit", stream) as report:
        report(1, 4, "step 0.10 Hz: ok")
        report(0, 0, "Ipopt iteration 7")  # a note: beside the bar, not a line of its own
        report(2, 4, "step 0.15 Hz: ok")
        assert report._tqdm.n == 2 and report._tqdm.total == 4
        report(1, 2, "further starts")  # a new total: the bar starts again
        assert report._tqdm.total == 2 and report._tqdm.n == 1
    text, printed = stream.getvalue(), capsys.readouterr().out
    assert printed.splitlines() == ["[1/4] step 0.10 Hz: ok", "[2/4] step 0.15 Hz: ok", "[1/2] further starts"]
    assert "fit: 1/4" in text and "00:00<" in text and "Ipopt iteration 7" in text  # elapsed<remaining, the note


def test_the_command_line_draws_bars_on_terminals_only():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    assert isinstance(for_terminal("fit", Terminal()), bar)
    assert not isinstance(for_terminal("fit", io.StringIO()), bar)


def test_the_commands_bar_on_a_terminal_starts_no_thread():
    """tqdm's monitor thread would stop a fit's profile checks and figures from being forked
    (dipfit.parallel forks only with one Python thread)."""
    import subprocess
    import sys

    code = ("import os, pty, sys, threading\n"
            "master, slave = pty.openpty(); sys.stderr = os.fdopen(slave, 'w')\n"
            "from dipfit.cli import _progress\n"
            "with _progress('fit') as report:\n"
            "    report(1, 2, 'step 0.10 Hz: ok')\n"
            "    print(threading.active_count(), type(report).__name__)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split()[-2:] == ["1", "bar"]


def test_a_fit_shows_a_bar_where_a_person_watches_and_nothing_elsewhere():
    """dp.fit's default: a bar on a terminal (without tqdm's monitor thread, so the fit's
    forks still run), nothing when stderr is a pipe."""
    import subprocess
    import sys

    code = ("import os, pty, sys, threading\n"
            "master, slave = pty.openpty()\n"
            "if sys.argv[1] == 'terminal': sys.stderr = os.fdopen(slave, 'w')\n"
            "from dipfit.progress import watched\n"
            "shown = watched('fit')\n"
            "if shown is not None:\n"
            "    shown(1, 2, 'step 0.10 Hz: ok')\n"
            "    threads = threading.active_count()\n"
            "    shown.close()\n"
            "    print('threads', threads)\n"
            "print('shown', type(shown).__name__)\n")
    for where, expected in (("terminal", ["threads", "1", "shown", "bar"]), ("pipe", ["shown", "NoneType"])):
        result = subprocess.run([sys.executable, "-c", code, where], capture_output=True, text=True)
        assert result.returncode == 0, result.stderr
        assert result.stdout.split()[-len(expected):] == expected


def test_a_solves_iterations_are_counted_from_its_own_start():
    """Ipopt's callback counts the iterations of every solve of a cached solver (further starts
    reuse it): a report gives this solve's count, which stays within its limit."""
    from dipfit.fitting.solve import _reporting

    said = []
    with _reporting(lambda k, n, message: said.append(message), "0.45 Hz", 0, 180) as reporting:
        for count in (151, 160):  # the callback's count after an earlier solve of 150 iterations
            reporting.last = float("-inf")
            reporting._report(count)
    assert "Ipopt iteration 1," in said[0] and "Ipopt iteration 10," in said[1]
