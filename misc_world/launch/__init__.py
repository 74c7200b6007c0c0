"""Commands that start runs: ``misc-sim`` (distributed or in-process) and ``misc-ctl``."""
