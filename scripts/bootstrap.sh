#!/usr/bin/env bash
# Creates the virtual environment when missing and installs regbench with its pinned dependencies.
#   scripts/bootstrap.sh demo   what `make demo` needs: the core (classical methods, the simulator, reports)
#   scripts/bootstrap.sh test   [default] every extra the tests use (learned, baselines, ray, test, browser), and
#                               the system's chromium and pdflatex for the report tests
# Idempotent and quick when nothing changed (a stamp holds the hash of the dependency files and the profile; a
# test set-up holds everything the demo needs).
set -euo pipefail
cd "$(dirname "$0")/.."

PROFILE=${1:-test}
case "$PROFILE" in
  demo) EXTRAS="" ;;
  test) EXTRAS="[learned,ray,test,browser,baselines]" ;;
  *) echo "usage: scripts/bootstrap.sh [demo|test]" >&2; exit 2 ;;
esac
VENV=${REGBENCH_VENV:-.venv}
PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}

if [ ! -x "$VENV/bin/python" ]; then
  echo "creating $VENV with $PYTHON"
  "$PYTHON" -m venv "$VENV"
fi

want=$(cat pyproject.toml constraints.txt | sha256sum | cut -d' ' -f1)
stamp="$VENV/.regbench-deps"
have=$(cat "$stamp" 2>/dev/null || true)
if [ "$have" != "$want $PROFILE" ] && [ "$have" != "$want test" ]; then
  echo "installing regbench ($PROFILE: ${EXTRAS:-the core}) and its pinned dependencies into $VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip
  # constraints.txt pins every transitive version we test with; torch==2.13.0 is the CPU build on disk here.
  "$VENV/bin/python" -m pip install -q -c constraints.txt -e ".$EXTRAS"
  echo "$want $PROFILE" > "$stamp"
fi

# Open3D's wheel links against the system's libusb-1.0.
if ! "$VENV/bin/python" -c "import open3d" >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing libusb-1.0-0 (needed by Open3D)"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0) >/dev/null
  else
    echo "error: Open3D needs the system library libusb-1.0: run 'sudo apt-get install libusb-1.0-0' (Debian/Ubuntu)" >&2
    exit 1
  fi
  "$VENV/bin/python" -c "import open3d" || { echo "error: open3d still fails to import" >&2; exit 1; }
fi

[ "$PROFILE" = test ] || exit 0
# The report tests render the HTML report in the system's headless Chromium and compile the LaTeX report with
# pdflatex (booktabs is in texlive-latex-recommended). Playwright drives the system browser: it downloads none.
missing=()
command -v chromium >/dev/null || missing+=(chromium)
command -v pdflatex >/dev/null || missing+=(texlive-latex-base texlive-latex-recommended)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing ${missing[*]} (for the HTML and LaTeX report tests)"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
      "${missing[@]}") >/dev/null
  else
    echo "warning: the report tests need ${missing[*]}: run 'sudo apt-get install ${missing[*]}' (Debian/Ubuntu);" \
         "without them those tests are skipped" >&2
  fi
fi

# The suite runs under the Turkish locale as well (its dotless I once broke every run's store): CI needs tr_TR.UTF-8.
if ! locale -a 2>/dev/null | grep -qi '^tr_TR\.utf-\?8$'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "generating the tr_TR.UTF-8 locale (for the locale tests)"
    if [ ! -f /etc/locale.gen ] || ! command -v locale-gen >/dev/null; then
      (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq locales) >/dev/null
    fi
    sed -i 's/^# *tr_TR.UTF-8/tr_TR.UTF-8/' /etc/locale.gen
    grep -q '^tr_TR.UTF-8' /etc/locale.gen || echo 'tr_TR.UTF-8 UTF-8' >> /etc/locale.gen
    locale-gen >/dev/null
  else
    echo "warning: the locale tests need tr_TR.UTF-8: run 'sudo apt-get install locales' and generate it" \
         "(locale-gen); without it those tests are skipped" >&2
  fi
fi
