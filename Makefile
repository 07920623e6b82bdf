# Set-up, run, test and lint of the SEA control suite. Needs only Python 3.11, pip and make:
# the first target that needs it creates .venv and installs everything into it.

PACKAGES := sea_plant sea_trajectory sea_controller sea_bringup_scripts
VENV := $(CURDIR)/.venv
# The ROS wheels are cp311: take python3.11, else python3 (checked to be 3.11 below). Looked
# up now, before PATH gets the venv.
ifndef PYTHON
PYTHON := $(shell command -v python3.11 || command -v python3)
endif

# The environment of every target: the venv is the ament prefix (the wheels do not set it),
# DDS discovery stays on loopback, the venv's tools come first. PYTHONPATH would shadow the
# installed packages with other copies (e.g. a sourced /opt/ros), so it is dropped.
export AMENT_PREFIX_PATH := $(VENV)
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export VIRTUAL_ENV := $(VENV)
export PATH := $(VENV)/bin:$(PATH)
unexport PYTHONPATH

PYTEST_TIMEOUT ?= 300

# Everything in the package folders but build output; folders too, so that an added or
# removed file also triggers a reinstall.
PACKAGE_SOURCES := $(shell find $(PACKAGES) \( -name build -o -name '*.egg-info' \
	-o -name __pycache__ \) -prune -o -print)

REQUIREMENTS_STAMP := $(VENV)/.requirements.stamp
PACKAGES_STAMP := $(VENV)/.packages.stamp

.PHONY: all setup run test lint clean distclean constraints ci-deps
.DEFAULT_GOAL := all

all: setup

setup: $(PACKAGES_STAMP)

$(VENV)/bin/python:
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || \
		{ echo "error: $(PYTHON) is not Python 3.11 (set PYTHON=/path/to/python3.11)" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)

$(REQUIREMENTS_STAMP): requirements.txt constraints.txt | $(VENV)/bin/python
	$(VENV)/bin/python -m pip install -c constraints.txt pip
	$(VENV)/bin/python -m pip install -r requirements.txt -c constraints.txt
	touch $@

# Non-editable install, built with the venv's pinned setuptools. The in-tree build folders
# go first: setuptools would otherwise ship files deleted from the sources since last time.
$(PACKAGES_STAMP): $(REQUIREMENTS_STAMP) $(PACKAGE_SOURCES)
	rm -rf $(addsuffix /build,$(PACKAGES)) $(addsuffix /*.egg-info,$(PACKAGES))
	$(VENV)/bin/python -m pip install --no-deps --force-reinstall --no-build-isolation \
		$(addprefix ./,$(PACKAGES))
	touch $@

run: $(PACKAGES_STAMP)
	sea run

test: $(PACKAGES_STAMP)
	pytest tests/ -q --timeout=$(PYTEST_TIMEOUT)

# Debian packages of the root-only tests (tests/test_netns.py: network namespaces, nftables),
# pinned to Debian 12's versions. Installed only as root where apt-get exists (CI); elsewhere
# nothing is done and those tests skip with their reason.
DEBIAN_PACKAGES := iproute2=6.1.0-3 nftables=1.0.6-2+deb12u2

ci-deps:
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		{ apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
			--no-install-recommends $(DEBIAN_PACKAGES); } || \
		echo "ci-deps: WARNING: could not install $(DEBIAN_PACKAGES) (a mirror that no" \
			"longer has these versions?); the tests that need them will skip, saying why"; \
	else \
		echo "ci-deps: not root or no apt-get: $(DEBIAN_PACKAGES) not installed"; \
	fi

lint: $(REQUIREMENTS_STAMP)
	ruff check .
	ruff format --check .

# Rewrite constraints.txt from the current venv, after a deliberate upgrade.
constraints: $(PACKAGES_STAMP)
	{ echo "# Full pinned set of the venv (pip freeze --all, without the project's four packages)."; \
	  echo "# Regenerate from a working venv with: make constraints"; \
	  $(VENV)/bin/python -m pip freeze --all $(foreach p,$(PACKAGES),--exclude $(subst _,-,$(p))); \
	} > constraints.txt

clean:
	rm -rf $(addsuffix /build,$(PACKAGES)) $(addsuffix /*.egg-info,$(PACKAGES)) \
		build install log out .pytest_cache .ruff_cache $(PACKAGES_STAMP)
	find . -path ./.venv -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
