# rigcal: every target creates .venv from the machine's python3 when it is missing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test lint bench clean package

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	rm -rf demo-session
	$(BIN)/rigcal demo --out demo-session

lint: $(STAMP)
	$(BIN)/ruff check app calib drivers testing tests bench packaging
	$(BIN)/lint-imports --no-cache

# the suite on both cores, one test file per worker (a file's fixtures are built once); one BLAS
# thread per worker, so that the two workers do not fight over the two cores
test: lint
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -n 2 --dist loadfile

bench: $(STAMP)
	$(BIN)/python -m bench

# one-folder bundle for bench PCs (dist/rigcal, dist/rigcal-VERSION-linux-x86_64.tar.gz),
# then its smoke test away from the source tree (pyinstaller comes with the dev extra)
package: $(STAMP)
	packaging/build.sh $(BIN)/python
	packaging/smoke_test.sh dist/rigcal

clean:
	rm -rf $(VENV) demo-session build dist
