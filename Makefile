# One command for the demo, one for the tests; each creates .venv/ on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test,bench]'
	touch $(STAMP)

# Exit 1 means the demo ran to the end with passes left undone (named on stderr): the realistic head's
# middle meatus, for one, no standard scope reaches within the safety model. Anything else fails make.
demo: install
	$(BIN)/endonav demo --out out/demo; rc=$$?; if [ $$rc -eq 1 ]; then echo "demo finished; passes or commands left undone are listed above"; elif [ $$rc -ne 0 ]; then exit $$rc; fi

test: install
	$(BIN)/python -m pytest -q -p no:cacheprovider -n 2 --dist loadfile

bench: install
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) out build
