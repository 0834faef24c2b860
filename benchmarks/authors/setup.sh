#!/usr/bin/env bash
# The authors' training code (Aloriosa/srmt) with its three pinned forks, in a folder and a virtual
# environment of its own, outside this package: nothing of it is imported by srmt.
#   bash benchmarks/authors/setup.sh [DIR]      (default DIR: ~/srmt-authors)
# AUTHORS_GIT=URL-or-folder-pattern, with NAME for the repository, clones from elsewhere, e.g. local
# mirrors: AUTHORS_GIT=/mirrors/Aloriosa+NAME/repo (default https://github.com/Aloriosa/NAME.git).
# Needs internet (GitHub, PyPI) and a C++ compiler (their planner is built by cppimport on first use).
set -euo pipefail
DIR=${1:-$HOME/srmt-authors}
SOURCE=${AUTHORS_GIT:-https://github.com/Aloriosa/NAME.git}
mkdir -p "$DIR"
clone() {  # name commit
    if [ ! -d "$DIR/$1/.git" ]; then git clone -q --no-checkout "${SOURCE//NAME/$1}" "$DIR/$1"; fi
    # sample-factory's ViZDoom scenarios (*.wad) are large binaries that MAPF never reads and that
    # snapshot mirrors leave out: without them in the work tree such a checkout succeeds.
    git -C "$DIR/$1" sparse-checkout set --no-cone '/*' '!*.wad'
    git -C "$DIR/$1" checkout -q "$2"
}
clone srmt c987bb4
clone sample-factory 4ff4e5e
clone pogema 22991c0
clone pogema-toolbox b70490c
python3 -m venv "$DIR/venv"
# Their environment file (srmt_env_export.yml) pins torch 1.13.1 and Python 3.10; torch 2.13 (CPU) and
# Python 3.11 work. numpy 1.23.5 is their pogema fork's ceiling; wandb 0.12 (their toolbox fork's pin)
# needs protobuf < 3.21, pkg_resources (setuptools < 81) and a tensorboard of that protobuf's time.
"$DIR/venv/bin/pip" install -q torch==2.13.0 transformers==4.43.3 numpy==1.23.5 gymnasium==0.28.1 pydantic==1.9.1 \
    cppimport==22.8.2 pybind11 -e "$DIR/pogema" -e "$DIR/sample-factory" -e "$DIR/pogema-toolbox"
"$DIR/venv/bin/pip" install -q "setuptools<81" "protobuf<3.21" "sentry-sdk<2" tensorboard==2.13.0
"$DIR/venv/bin/pip" check
echo "ready: $DIR (train with: bash benchmarks/authors/train.sh srmt 1 $DIR)"
