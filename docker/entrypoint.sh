#!/usr/bin/env bash
# Entrypoint of the debate2create images (installed as /usr/local/bin/d2c-entrypoint).
#
# 1. Secrets mounted as files: for every NAME_FILE=/path whose NAME is PGPASSWORD or a D2C_* variable
#    (D2C_API_TOKEN, D2C_OPENAI_API_KEY, D2C_LLM__API_KEY, ...), NAME is exported with the file's
#    content (trailing newlines dropped) and NAME_FILE is unset. An empty file sets nothing. Setting
#    both NAME and NAME_FILE is an error. Values are never printed.
# 2. D2C_WAIT_FOR_GPUS=N: before the command, wait until the Ray cluster at RAY_ADDRESS offers N GPUs
#    (at most D2C_WAIT_TIMEOUT_S seconds, default 600), so the orchestrator's trainer pool, which
#    counts the cluster's GPUs once when it starts, sees every worker.
# 3. exec the command: it becomes PID 1's program, so the container runtime's signals reach it.
set -euo pipefail

for var in $(compgen -e); do
  case "$var" in
    PGPASSWORD_FILE | D2C_*_FILE) ;;
    *) continue ;;
  esac
  name="${var%_FILE}"
  path="${!var}"
  if [[ -n "${!name:-}" ]]; then
    echo "d2c-entrypoint: both $name and $var are set; set only one of them" >&2
    exit 64
  fi
  if [[ ! -f "$path" || ! -r "$path" ]]; then
    echo "d2c-entrypoint: $var=$path is not a readable file" >&2
    exit 64
  fi
  value="$(<"$path")"
  unset "$var"
  if [[ -n "$value" ]]; then
    export "$name=$value"
  fi
done
unset value

if [[ -n "${D2C_WAIT_FOR_GPUS:-}" ]]; then
  d2c-wait-for-ray --gpus "$D2C_WAIT_FOR_GPUS" --timeout "${D2C_WAIT_TIMEOUT_S:-600}"
fi

if [[ $# -eq 0 ]]; then
  echo "d2c-entrypoint: no command given" >&2
  exit 64
fi
exec "$@"
