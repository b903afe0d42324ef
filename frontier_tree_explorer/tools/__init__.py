"""Command-line tools: the headless simulator, the bench, bag record/replay, CARMEN conversion."""
