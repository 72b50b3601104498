# The README's two commands: `make demo` and `make test`. Both bootstrap first (idempotent).
.PHONY: bootstrap demo test bench clean

bootstrap:
	@bash tools/bootstrap.sh

demo: bootstrap
	@bash tools/demo.sh

test: bootstrap
	@bash tools/run_tests.sh $(PYTEST_ARGS)

bench: bootstrap
	@bash -c '. tools/env.sh && for b in bench/bench_*.py; do echo "== $$b"; python $$b || exit 1; done'

clean:
	rm -rf build install log
