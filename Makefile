# One entry point for people and CI: `make demo`, `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo figures test bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p out
	$(BIN)/attnplan solve examples/figure4.yaml -o out/figure4.plan.json --table
	$(BIN)/attnplan check examples/figure4.yaml out/figure4.plan.json
	$(BIN)/attnplan generate --robots 8 --operators 2 --size 40x40 --seed 4 --no-collisions -o out/scenario.yaml
	$(BIN)/attnplan solve out/scenario.yaml --replan joint -o out/scenario.plan.json
	$(BIN)/attnplan check out/scenario.yaml out/scenario.plan.json
	$(BIN)/attnplan show out/figure4.plan.json -o out/figure4.png
	$(BIN)/attnplan show out/scenario.plan.json --problem out/scenario.yaml -o out/scenario.png
	$(BIN)/attnplan show out/scenario.plan.json --problem out/scenario.yaml -o out/scenario.gif
	$(BIN)/attnplan show out/scenario.plan.json --problem out/scenario.yaml -o out/scenario.html
	$(BIN)/attnplan simulate out/figure4.plan.json --runs 50 --speed-noise 0.2 --message-loss 0.1 --stall-prob 0.02 --seed 1 --trace out/figure4.realised.json
	$(BIN)/attnplan show out/figure4.plan.json --compare out/figure4.realised.json --what compare -o out/figure4-realised.png
	$(BIN)/attnplan solve examples/figure4.yaml --robust --speed-noise 0.2 -o out/figure4.robust.json -q
	$(BIN)/attnplan simulate out/figure4.plan.json out/figure4.robust.json --runs 50 --speed-noise 0.2 --seed 1
	$(BIN)/attnplan solve examples/figure4-accel.yaml -o out/figure4-accel.plan.json
	$(BIN)/attnplan show out/figure4-accel.plan.json --what timeline speed -o out/figure4-accel.png
	$(BIN)/attnplan solve examples/team12.yaml -o out/team12.plan.json
	$(BIN)/attnplan check examples/team12.yaml out/team12.plan.json
	$(BIN)/attnplan simulate out/team12.plan.json --runs 20 --confirm-delay lognormal:2,0.5 --seed 1
	@echo "figures: out/figure4.png out/figure4-realised.png out/figure4-accel.png out/scenario.png out/scenario.gif; viewer: out/scenario.html (open it in a browser)"

# The README's figures, from the demo scenario (docs/figures/).
figures: $(STAMP)
	$(BIN)/python docs/make_figures.py

# The suite starts hundreds of attnplan processes; with PYTHONDONTWRITEBYTECODE set (some
# sandboxes set it) each would compile the package from source again (0.5 s a start).
test: $(STAMP)
	env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[bench]"
	$(BIN)/python bench/scheduling.py
	$(BIN)/python bench/rrt.py
	$(BIN)/python bench/workspace.py
	$(BIN)/python bench/sweep.py
	$(BIN)/python bench/collisions.py
	$(BIN)/python bench/mapf_discrete.py
	$(BIN)/python bench/mapf.py
	$(BIN)/python bench/mapf.py --extra
	$(BIN)/python bench/mapf.py --den520d
	$(BIN)/python bench/shared_map_faults.py
	$(BIN)/python bench/robust.py
	$(BIN)/python bench/dynamics.py
	$(BIN)/python bench/team.py
	$(BIN)/python bench/confirm.py
	$(BIN)/python bench/console.py
	$(BIN)/python bench/soak.py
	$(BIN)/python bench/soak_quality.py
	$(BIN)/python bench/vda5050.py

clean:
	rm -rf $(VENV) out build src/*.egg-info
