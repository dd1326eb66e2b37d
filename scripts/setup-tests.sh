# Set-up of a fresh machine for the test suite, sourced by scripts/test-all.sh (so the exported
# BENTHIC_PYTHON reaches the tests). Idempotent and quick when everything is there.
#   - Debian packages: systemd (systemd-analyze verifies systemd/benthic.service,
#     tests/it/systemd.rs) and can-utils (canplayer/candump for the vcan replay tests; the UML
#     guest runs on the host's /usr, so they are installed on the host). Installed with apt-get
#     when missing and this is root on Debian; otherwise the script stops and says what to install.
#   - rustfmt and clippy (rustup components) when missing.
#   - a private python venv under target/ with cantools (the DBC cross-check) and the PyPI mcap
#     reader (the recording tests), unless BENTHIC_PYTHON names one already.
#   - User-Mode Linux for the vcan tests where the kernel has no vcan (scripts/vcan/fetch.sh).
# BENTHIC_SKIP_PYTHON=1 / BENTHIC_SKIP_VCAN=1 skip those parts on purpose (the tests then say so).

setup_missing=()
command -v systemd-analyze >/dev/null || setup_missing+=(systemd)
{ command -v canplayer >/dev/null && command -v candump >/dev/null; } || setup_missing+=(can-utils)
if [ ${#setup_missing[@]} -gt 0 ]; then
  if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
    echo "setup-tests: installing ${setup_missing[*]} (apt-get)" >&2
    apt-get update -q >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
      "${setup_missing[@]}" >/dev/null
  else
    echo "setup-tests: the tests need the Debian packages: ${setup_missing[*]}" >&2
    echo "  install them (sudo apt-get install ${setup_missing[*]}) and run again" >&2
    exit 1
  fi
fi

if command -v rustup >/dev/null; then
  for c in rustfmt clippy; do
    rustup component list --installed 2>/dev/null | grep -q "^$c" || rustup component add "$c"
  done
fi

if [ "${BENTHIC_SKIP_PYTHON:-0}" != "1" ] && [ -z "${BENTHIC_PYTHON:-}" ]; then
  setup_venv=target/py-tools
  if ! "$setup_venv/bin/python" -c 'import cantools, mcap' 2>/dev/null; then
    mkdir -p target
    python3 -m venv "$setup_venv"
    "$setup_venv/bin/pip" install -q 'cantools==45.1.0' 'mcap==1.6.0'
  fi
  export BENTHIC_PYTHON=$PWD/$setup_venv/bin/python
fi

# The vcan guest, fetched now so that a missing package list fails here, not mid-suite. A host
# whose kernel has vcan does not need it (scripts/vcan/test.sh decides); fetching is harmless.
if [ "${BENTHIC_SKIP_VCAN:-0}" != "1" ] && command -v apt-get >/dev/null; then
  scripts/vcan/fetch.sh
fi
