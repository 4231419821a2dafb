"""`upaa bench`: timings written as JSON and a markdown table, each beside its target and a reference.

The machine has other work on it, so absolute times drift: every benchmark runs its reference in the
same invocation (the transport floor beside the loop, numpy beside the controller tick) and reports
ratios as well as times, with the load average before and after.

    upaa bench [transport|loop|lockstep|core|sim|host ...] [--out out/bench]   (default: all of them)

One module per benchmark, each with run(args) -> {rows, details}; runner.py writes the files.
"""
