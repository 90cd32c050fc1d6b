#!/usr/bin/env bash
# Run a command inside contarm's ROS 2 environment: scripts/with_env.sh <cmd> [args...]
set -eo pipefail
# shellcheck disable=SC1091
source "$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/env.sh"
exec "$@"
