"""A throwaway sweep engine in one file: every pair of every cell evaluated in the driver's own process, one after
the other. It is what the engine contract asks and nothing more (tests/test_sweep.py runs a sweep on it)."""

from regbench.engine.worker import PairEvaluator


class SerialEngine:
    name = "serial"

    @classmethod
    def from_options(cls, options, sweep_workers):
        return cls(options.threads)

    def __init__(self, threads):
        self.threads, self.started, self.closed = threads, False, False

    def start(self):
        self.started = True

    def run(self, folders):
        for folder in folders:
            evaluator = PairEvaluator(folder.plan.opts.recipe, self.threads)
            yield "start", folder, None
            for spec in folder.todo:
                yield "row", folder, evaluator.evaluate(spec)

    def close(self):
        self.closed = True
