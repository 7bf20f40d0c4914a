#!/usr/bin/env bash
# Regenerate the synthetic sample logs bit for bit (see sample_logs/README.md).
#
#   bash sample_logs/regenerate.sh [OUTDIR [NAME ...]]
#
# OUTDIR defaults to this folder; NAMEs (e.g. paper_multisine) pick some logs.
# The `sysid` command used is $SYSID, else the one next to the active python,
# else `sysid` on PATH. Every run is seeded and the provenance date is pinned
# (SOURCE_DATE_EPOCH), so the files come out byte-identical.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
out="${1:-$here}"
shift || true
only=("$@")
if [ -z "${SYSID:-}" ]; then
    if [ -x "$here/../.venv/bin/sysid" ]; then SYSID="$here/../.venv/bin/sysid"; else SYSID=sysid; fi
fi
export SOURCE_DATE_EPOCH=1767225600  # 2026-01-01T00:00:00Z
want() {
    [ ${#only[@]} -eq 0 ] && return 0
    local n
    for n in "${only[@]}"; do [ "$n" = "$1" ] && return 0; done
    return 1
}
mkdir -p "$out"
cd "$out"

# The paper's bench (Table 1, R = 1) at 10 kHz, open-loop multisine torque: 1 sample delay,
# 1.5 kHz current loop with noise, cogging ripple, friction, 2^18 / 2^20 count encoders,
# torque sensor noise and offset. 2 realizations x 4 periods of 2 s (first one transient),
# random-odd grid 1.5-499.5 Hz at 0.5 Hz resolution.
if want paper_multisine; then
    "$SYSID" simulate multisine --plant paper --samples 20000 --fmin 1 --fmax 500 --grid random-odd \
        --rms 0.2 --periods 4 --transient-periods 1 --realizations 2 --seed 1 \
        --torque-decimals 5 --angle-decimals 8 --quiet --out paper_multisine.csv.gz
fi

# A cobot joint (R = 101) with a harmonic-drive three-segment stiffness curve (T1 = 14, T2 = 48 N m,
# K1/K2/K3 = 3.1e4/5.0e4/5.7e4 N m/rad) and 2 N m hysteresis: load side held, 3 triangular
# motor-torque cycles of 10 s up to 1.5 T2 at the joint, logged at 1 kHz.
if want stiffness_sweep; then
    "$SYSID" simulate stiffness --plant cobot --fs 1000 --cycles 3 --period 10 --seed 2 \
        --torque-decimals 4 --angle-decimals 9 --quiet --out stiffness_sweep.csv.gz
fi

# Closed-loop joint-torque control on the paper's bench (evaluation stage, docs/controllers.md): joint torque
# 0 N m under a 1 Hz, 0.5 N m sinusoidal load disturbance d_L, 1.5 s at 10 kHz, tau_Q = 0.02 s, the
# paper setting's PID (experiments.paper.PAPER_PID). Fig. 10 setting: Conv1, Conv2 with K_n = K, Prop;
# Fig. 14 setting: Conv1 and Prop with the motor-side DOB, Conv2 with K_n = 5 K, which is unstable:
# the bench's 3 N m drive torque limit turns the divergence into a saturated oscillation.
for spec in "conv1:1:" "conv2_kn1:1:" "prop:1:" "conv1_mdob:5:--motor-dob" "conv2_kn5:5:" "prop_mdob:5:--motor-dob"; do
    name="${spec%%:*}"; rest="${spec#*:}"; kn="${rest%%:*}"; flag="${rest#*:}"
    method="${name%%_*}"
    if want "disturbance_$name"; then
        # shellcheck disable=SC2086
        "$SYSID" simulate disturbance --plant paper --controller "$method" --kn-ratio "$kn" $flag \
            --duration 1.5 --amplitude 0.5 --freq 1 --seed 5 \
            --torque-decimals 5 --angle-decimals 8 --quiet --out "disturbance_$name.csv.gz"
    fi
done
