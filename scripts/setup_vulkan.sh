#!/usr/bin/env bash
# Provide a Vulkan driver that SAPIEN (ManiSkill 3) accepts, without touching the system.
#
#   scripts/setup_vulkan.sh            # idempotent; prints the variables to export
#   eval "$(scripts/setup_vulkan.sh --env)"   # only the export lines, on stdout
#
# * Where the system Mesa lavapipe is new enough (Mesa >= 23, e.g. Debian 13) it is used.
# * Otherwise (Debian 12: Mesa 22 is rejected by SAPIEN) the `mesa-vulkan-drivers` package of
#   the <codename>-backports suite, plus the backports libraries it needs that the system
#   lacks (libLLVM, libdrm, ...), are fetched with `apt-get download` and unpacked with
#   `dpkg-deb -x` into third_party/mesa (git-ignored). The archive address is taken from the
#   machine's own apt source list; a temporary source list and package lists under
#   third_party/mesa/apt are used, nothing is added to the system's apt configuration.
# * An ICD json pointing at the unpacked libvulkan_lvp.so is written to
#   third_party/mesa/lvp_icd.json. finevla_policy/sim/vulkan.py finds it on its own.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEST="${FINEVLA_MESA_DIR:-$ROOT/third_party/mesa}"
ICD="$DEST/lvp_icd.json"
STAMP="$DEST/.complete"
ENV_ONLY=0
[[ "${1:-}" == "--env" ]] && ENV_ONLY=1

log() { if [[ $ENV_ONLY == 1 ]]; then echo "$*" >&2; else echo "$*"; fi; }
die() { echo "setup_vulkan: $*" >&2; exit 1; }

ARCH="$(dpkg --print-architecture 2>/dev/null || echo amd64)"
MULTIARCH="$(gcc -print-multiarch 2>/dev/null || echo x86_64-linux-gnu)"
# shellcheck disable=SC1091
. /etc/os-release
CODENAME="${VERSION_CODENAME:-}"

emit_env() {  # $1 = icd json, $2 = optional extra library dir
    if [[ $ENV_ONLY == 1 ]]; then
        echo "export VK_ICD_FILENAMES=$1"
        [[ -n "${2:-}" ]] && echo "export LD_LIBRARY_PATH=$2\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
    else
        echo "Vulkan driver ready. Export (finevla_policy.sim.vulkan does this by itself):"
        echo "  export VK_ICD_FILENAMES=$1"
        [[ -n "${2:-}" ]] && echo "  export LD_LIBRARY_PATH=$2\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
    fi
    return 0
}

system_mesa_major() {
    dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | sed -E 's/^[0-9]+://; s/[.].*//'
}

# 1. The system Mesa is new enough: use it.
SYS_ICD="/usr/share/vulkan/icd.d/lvp_icd.$(uname -m).json"
SYS_MAJOR="$(system_mesa_major || true)"
if [[ -f "$SYS_ICD" && -n "$SYS_MAJOR" && "$SYS_MAJOR" -ge 23 ]]; then
    log "system Mesa $SYS_MAJOR lavapipe is new enough"
    emit_env "$SYS_ICD"
    exit 0
fi

# 2. Already unpacked.
if [[ -f "$STAMP" && -f "$ICD" ]]; then
    log "using $DEST ($(cat "$STAMP"))"
    emit_env "$ICD" "$DEST/root/usr/lib/$MULTIARCH"
    exit 0
fi

[[ -n "$CODENAME" ]] || die "cannot tell the Debian codename from /etc/os-release"
command -v apt-get >/dev/null || die "apt-get not found: install a Vulkan driver (Mesa >= 23 lavapipe) yourself and export VK_ICD_FILENAMES"

# 3. The Debian archive address and keyring, from the machine's own apt sources.
#    deb822 (*.sources) first, then one-line lists. Prints "URI KEYRING".
find_archive() {
    local f
    for f in /etc/apt/sources.list.d/*.sources; do
        [[ -f "$f" ]] || continue
        awk -v cn="$CODENAME" '
            function flush() { if (uri != "" && suites ~ ("(^| )" cn "( |$)") && types ~ /(^| )deb( |$)/) { print uri, (key == "" ? "-" : key); found = 1; exit } uri = ""; suites = ""; key = ""; types = "" }
            /^[[:space:]]*$/ { flush(); next }
            /^#/ { next }
            /^URIs:/ { uri = $2 }
            /^Suites:/ { $1 = ""; suites = $0 }
            /^Types:/ { $1 = ""; types = $0 }
            /^Signed-By:/ { key = $2 }
            END { if (!found) flush() }' "$f"
    done | head -n1
    local l
    for l in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [[ -f "$l" ]] || continue
        awk -v cn="$CODENAME" '$1 == "deb" {
            key = "-"; i = 2
            if ($2 ~ /^\[/) { while (i <= NF && $i !~ /\]$/) { if ($i ~ /signed-by=/) { sub(/.*signed-by=/, "", $i); key = $i } i++ }
                              if ($i ~ /signed-by=/) { sub(/.*signed-by=/, "", $i); sub(/\]$/, "", $i); key = $i } i++ }
            if ($(i + 1) == cn) { print $i, key; exit } }' "$l"
    done | head -n1
}
read -r ARCHIVE KEYRING < <(find_archive | head -n1) || true
[[ -n "${ARCHIVE:-}" ]] || die "no apt source for suite '$CODENAME' found in /etc/apt"
[[ "$KEYRING" == "-" || ! -f "$KEYRING" ]] && KEYRING="/usr/share/keyrings/debian-archive-keyring.gpg"
log "archive: $ARCHIVE  suite: $CODENAME-backports"

# 4. Temporary apt state under the project folder.
APT="$DEST/apt"
mkdir -p "$APT/lists/partial" "$APT/cache/archives/partial" "$APT/debs"
cat > "$APT/sources.list" <<EOF
deb [signed-by=$KEYRING] $ARCHIVE $CODENAME main
deb [signed-by=$KEYRING] $ARCHIVE $CODENAME-updates main
deb [signed-by=$KEYRING] $ARCHIVE $CODENAME-backports main
EOF
APT_OPTS=(-o "Dir::Etc::SourceList=$APT/sources.list" -o "Dir::Etc::SourceParts=/dev/null"
          -o "Dir::State::Lists=$APT/lists" -o "Dir::Cache=$APT/cache"
          -o "Dir::Cache::pkgcache=" -o "Dir::Cache::srcpkgcache="
          -o "Debug::NoLocking=1" -o "APT::Sandbox::User=$(id -un)")
log "updating the temporary package lists"
apt-get "${APT_OPTS[@]}" -qq update >&2

# 5. What the backports driver needs beyond the installed system, as "name=version" lines.
PKGS="$(apt-get "${APT_OPTS[@]}" -s install --no-install-recommends \
        "mesa-vulkan-drivers/$CODENAME-backports" 2>/dev/null \
        | awk '/^Inst / { v = $3; if (v ~ /^\[/) v = $4; gsub(/[()]/, "", v); print $2 "=" v }')"
[[ -n "$PKGS" ]] || die "apt could not resolve mesa-vulkan-drivers from $CODENAME-backports"
log "fetching: $(echo "$PKGS" | tr '\n' ' ')"
( cd "$APT/debs" && rm -f ./*.deb && apt-get "${APT_OPTS[@]}" -qq download $PKGS >&2 )

# 6. Unpack and write the ICD json.
rm -rf "$DEST/root"
mkdir -p "$DEST/root"
for deb in "$APT/debs"/*.deb; do dpkg-deb -x "$deb" "$DEST/root"; done
LIB="$DEST/root/usr/lib/$MULTIARCH/libvulkan_lvp.so"
[[ -f "$LIB" ]] || die "the unpacked package lacks $LIB"
API="$(cat "$DEST"/root/usr/share/vulkan/icd.d/lvp_icd*.json 2>/dev/null \
       | sed -nE 's/.*"api_version"[^"]*"([^"]+)".*/\1/p' | head -n1 || true)"
cat > "$ICD" <<EOF
{
    "ICD": {
        "api_version": "${API:-1.3.0}",
        "library_path": "$LIB"
    },
    "file_format_version": "1.0.0"
}
EOF
VER="$(dpkg-deb -f "$(ls "$APT"/debs/mesa-vulkan-drivers_*.deb | head -n1)" Version)"
echo "mesa-vulkan-drivers $VER ($ARCH) from $CODENAME-backports" > "$STAMP"
rm -rf "$APT/debs" "$APT/cache"
log "unpacked Mesa $VER into $DEST"
emit_env "$ICD" "$DEST/root/usr/lib/$MULTIARCH"
