# The same run as .ci/run: Chromium from Debian, .venv from the project's files, `make test`.
# Debian bookworm's Python 3.11 is the Python the pins of constraints.txt were made on.
name: CI

on:
  push:
  pull_request:

jobs:
  test:
    runs-on: ubuntu-latest
    container: python:3.11-bookworm
    timeout-minutes: 30
    env:
      CI: "true"
      VSLIB_CI_OUTPUT: build/ci
    steps:
      - uses: actions/checkout@v4
      - name: make test (installs Chromium, builds .venv, runs pytest)
        run: bash .ci/run
      - name: Keep the executed notebooks, figures and book screenshots
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: notebooks-figures-screenshots
          path: |
            build/ci/notebooks/
            build/ci/figures/
            build/ci/site/
          if-no-files-found: warn
          retention-days: 14
