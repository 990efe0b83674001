"""``skinjax reproduce``: the paper's experiment end to end, with its tables side by side.

``reference`` holds the paper's numbers, ``experiment`` the grid and the run, ``tables`` our
tables beside the paper's, ``figures`` and ``report`` the written outputs.
"""
