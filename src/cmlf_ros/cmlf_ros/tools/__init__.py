"""Command-line programs (simulator, dataset builder, trainer, evaluator, bag tools)."""
