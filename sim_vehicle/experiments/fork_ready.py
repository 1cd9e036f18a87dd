"""Imported last by the fork server that a LocalCluster's workers are forked from
(fanout._forkserver's preload): freezes what the server imported (gc.freeze).

Python's own advice for a process that forks without exec: freeze right before forking, so
that no collection in the children (here: the full ones during the flights) scans the
inherited objects and unshares their pages. And the server's exit, when the client ends,
would otherwise collect them all: 0.5 s during which it still holds the client's stdout and
stderr, so a shell pipe or a caller reading them waited that long after the sweep had ended
(benchmarks/campaign_scaling.py, docs/results.md "Scale").
"""

import gc

gc.freeze()
