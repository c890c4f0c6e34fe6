# Sourced by the TLS benchmarks: make_cell_certs DIR SAN writes a throwaway CA and one
# certificate for the router and every member of a cell (EC P-256, subjectAltName SAN, e.g.
# "DNS:localhost" or "IP:10.0.0.1"), and append_tls_config FILE DIR appends the [zenoh] keys
# that use them (mutual TLS). The config's last table must be [zenoh].
make_cell_certs() {
  local dir=$1 san=$2
  local key=(-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes)
  _ssl req -x509 "${key[@]}" -keyout "$dir/ca.key" -out "$dir/ca.pem" -days 2 -subj /CN=bench-ca
  printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\n' "$san" > "$dir/san.ext"
  _ssl req "${key[@]}" -keyout "$dir/cell.key" -out "$dir/cell.csr" -subj /CN=grasp-cell
  _ssl x509 -req -in "$dir/cell.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial -out "$dir/cell.pem" -days 2 -extfile "$dir/san.ext"
}
append_tls_config() {
  local file=$1 dir=$2
  grep '^\[' "$file" | tail -n 1 | grep -qx '\[zenoh\]' || { echo "$file: [zenoh] is not its last table" >&2; return 1; }
  cat >> "$file" <<TOML
tls_ca_file = "$dir/ca.pem"
tls_cert_file = "$dir/cell.pem"
tls_key_file = "$dir/cell.key"
tls_mtls = true
TOML
}
_ssl() { openssl "$@" > /dev/null 2>&1 || { echo "openssl $*: failed" >&2; exit 1; }; }
