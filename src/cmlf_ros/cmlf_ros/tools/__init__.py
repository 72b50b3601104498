"""Command-line programs (simulator, replay, pipeline, offline inference, belief report, bag tools)."""
