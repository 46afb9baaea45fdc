"""Suite-wide set-up."""

from __future__ import annotations

import signal

import pytest


def pytest_configure(config: pytest.Config) -> None:
    # A shell without job control (a script's `cmd &`, nohup from one) starts a background command with SIGINT
    # ignored, and an ignored signal stays ignored through fork and exec: the Ctrl-C tests' children would never
    # see their Ctrl-C, nor would the fake robots the benchmarks stop with it. With a handler here, every child
    # starts with the default (a handler is reset to it by exec), so the suite tests Ctrl-C wherever it is run from.
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
