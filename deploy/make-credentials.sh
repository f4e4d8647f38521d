#!/usr/bin/env bash
# Makes the coordinator's user/password dictionary and one credentials file
# per user, with random passwords, into DIR (default deploy/certs):
#   deploy/make-credentials.sh [DIR] [USER ...]      (default users: worker)
# DIR/users.txt is the coordinator's `dictionary_file`; DIR/USER.credentials
# (`user:password`) is what `--credentials` reads. Only `worker` is allowed by
# deploy/secure/coordinator.json5's access-control list: any other user can
# log in and is then denied everything.
set -euo pipefail
dir="${1:-$(dirname "$0")/certs}"
shift || true
users=("$@")
[ ${#users[@]} -gt 0 ] || users=(worker)
mkdir -p "$dir"
umask 077
: > "$dir/users.txt"
for user in "${users[@]}"; do
  password=$(openssl rand -hex 16)
  echo "$user:$password" >> "$dir/users.txt"
  echo "$user:$password" > "$dir/$user.credentials"
done
echo "credentials for ${users[*]} in $dir (users.txt for the coordinator)"
