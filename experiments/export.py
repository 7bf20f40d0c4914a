"""Controller export: the discretized blocks of a controller as difference-equation coefficients.

``sysid export`` writes what a firmware needs to run a controller of
:mod:`experiments.controllers` exactly as the library runs it: for every block (PID, Q filters,
the torsion-angle DOB's Q P_n^-1, the filtered-DOB filter F, the motor-side DOB filters) its
second-order sections, what its input is made of, and how the command is formed.

Per-sample algorithm (the same as :meth:`experiments.controllers.Controller.step`):

1. Read the sensors of sample k: ``tau_ref, tau_s`` [N m], ``theta_m, theta_l`` [rad].
2. For each block in the listed order, except the loop block: form its input
   ``w = sum(coef * value)`` over its ``input`` entries (signals or earlier blocks' outputs), and
   run its sections in cascade. Each section, direct form II transposed, with states s1, s2
   (zero at start)::

       y  = b0 w + s1
       s1 = b1 w - a1 y + s2
       s2 = b2 w - a2 y

   (the output y of one section is the input w of the next; the block output is the last y).
3. Without a loop block: ``T_M = sum(command[b] * y_b)``.
4. With a loop block L (a DOB's Q filter, whose input contains the command ``T_M`` of the same
   sample with coefficient c): compute its free response ``y0`` (run its sections with w = 0
   *without* updating the states), ``D = product of its sections' b0``, and ``rest`` (its input
   without the T_M term). Then, with g = command[L] and ``acc = sum(command[b] * y_b)`` over the
   other blocks::

       T_M = (acc + g (y0 + D rest)) / (1 - g D c)

   and finally run L's sections with ``w = c T_M + rest``, updating its states.
5. Send T_M [N m] (it reaches the motor ``delay_samples`` later).

Formats: JSON (schema ``sysid.controller/1``; its ``controller`` table is the sidecar's
``[controller]`` table and rebuilds the same controller) and a C header (the same numbers as
``static const double`` arrays printed with 17 significant digits, parameters and units in
comments, and a reference ``static inline`` implementation of the algorithm above).
"""

from __future__ import annotations

import json
import math
import re

import numpy as np

from sysid.errors import InputError
from sysid.model import TwoMassParams

from .controllers import INPUTS, ControllerSpec, Nominal, PIDGains, discrete_blocks

__all__ = [
    "SCHEMA",
    "EXPORT_CONTROLLERS",
    "FORMATS",
    "parse_pid",
    "export_spec",
    "export_document",
    "to_json",
    "to_c_header",
]

SCHEMA = "sysid.controller/1"
#: ``--controller`` choices: ``motor-dob`` is Conv1 (the PID) with the motor-side DOB.
EXPORT_CONTROLLERS = ("conv1", "conv2", "prop", "motor-dob")
FORMATS = ("json", "c-header")

UNITS = {
    "J_M": "kg m^2",
    "J_L": "kg m^2",
    "D_M": "N m s/rad",
    "D_L": "N m s/rad",
    "K": "N m/rad",
    "K_n": "N m/rad",
    "R": "-",
    "delay": "s",
    "sample_time": "s",
    "tau_q": "s",
    "kp": "N m/N m",
    "ki": "1/s",
    "kd": "s",
    "tau_d": "s",
    "tau_ref": "N m",
    "tau_s": "N m",
    "theta_m": "rad",
    "theta_l": "rad",
    "T_M": "N m",
}


def parse_pid(text: str, option: str = "--pid") -> PIDGains:
    """``"kp,ki,kd,tau_d"`` (SI: -, 1/s, s, s) -> :class:`PIDGains`; errors name ``option``."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 4:
        raise InputError(f"{option} {text!r}: expected four numbers kp,ki,kd,tau_d")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{option} {text!r}: expected four numbers kp,ki,kd,tau_d") from None
    try:
        return PIDGains(*values)
    except InputError as exc:
        raise InputError(f"{option} {text!r}: {exc}") from None


def export_spec(
    plant: TwoMassParams,
    sample_time: float,
    controller: str = "prop",
    pid: PIDGains | None = None,
    K_n: float | None = None,
    motor_dob: bool = False,
    tau_q: float = 0.02,
    order: int = 2,
    discretization: str = "tustin",
    delay_samples: int = 1,
) -> ControllerSpec:
    """The controller to export, with nominal parameters taken from ``plant``.

    ``controller`` is one of :data:`EXPORT_CONTROLLERS`; ``K_n`` [N m/rad] defaults to
    ``plant.K`` for conv2; ``pid`` is required (the PID must be tuned for the plant).
    """
    if controller not in EXPORT_CONTROLLERS:
        raise InputError(f"--controller {controller!r}: expected one of {', '.join(EXPORT_CONTROLLERS)}")
    if pid is None:
        raise InputError("--pid: missing, expected kp,ki,kd,tau_d (or --kp/--ki/--kd/--tau-d)")
    method = "conv1" if controller == "motor-dob" else controller
    motor_dob = bool(motor_dob or controller == "motor-dob")
    if method == "conv2" and K_n is None:
        K_n = plant.K
    try:
        return ControllerSpec(
            method=method,
            motor_dob=motor_dob,
            sample_time=sample_time,
            delay_samples=delay_samples,
            discretization=discretization,
            pid=pid,
            tau_q=tau_q,
            order=order,
            K_n=K_n if method == "conv2" else None,
            nominal=Nominal.from_params(plant),
        )
    except InputError as exc:
        msg = str(exc)
        for key, flag in _FLAGS:
            msg = msg.replace(key, flag)
        raise InputError(msg) from None


# sidecar-table names -> the ``sysid export`` options that set them (error messages)
_FLAGS = (
    ("[controller] sample_time", "--sample-time"),
    ("[controller] delay_samples", "--delay-samples"),
    ("[controller] discretization", "--discretization"),
    ("[controller].dob order", "--order"),
    ("[controller].dob tau_q", "--tau-q"),
    ("[controller].dob K_n", "--kn"),
    ("[controller] motor_dob = true with method = 'conv2'", "--motor-dob with --controller conv2"),
)


def export_document(spec: ControllerSpec, parameters: dict | None = None, provenance: dict | None = None) -> dict:
    """The export as a plain dict (the JSON document).

    Parameters
    ----------
    spec : ControllerSpec
    parameters : dict, optional
        The source parameter file's values (SI, keys of docs/file-formats.md), recorded with units.
    provenance : dict, optional
        Tool, inputs with SHA-256, date and command (see :func:`sysid.fileio.provenance`).
    """
    net = discrete_blocks(spec)
    blocks = []
    for b in net.blocks:
        sos = b.sos
        blocks.append(
            {
                "name": b.name,
                "description": b.description,
                "input": {k: float(v) for k, v in b.inputs.items()},
                "sections": [{"b": [float(x) for x in row[:3]], "a": [float(x) for x in row[3:]]} for row in sos],
                "feedthrough": float(np.prod(sos[:, 0])),
            }
        )
    doc = {
        "schema": SCHEMA,
        "label": spec.label,
        "controller": spec.to_table(),
        "inputs": list(INPUTS),
        "output": "T_M",
        "units": {k: UNITS[k] for k in ("sample_time", "tau_q", "kp", "ki", "kd", "tau_d", "K_n", "J_M", "J_L", "D_M", "D_L", "R")}
        | {k: UNITS[k] for k in INPUTS + ("T_M",)},
        "section_form": "direct form II transposed: y = b0 w + s1; s1 = b1 w - a1 y + s2; s2 = b2 w - a2 y",
        "blocks": blocks,
        "command": {k: float(v) for k, v in net.command.items()},
        "loop": net.loop,
    }
    if parameters:
        doc["parameters"] = {k: float(v) for k, v in parameters.items()}
    if provenance:
        doc["provenance"] = provenance
    return doc


def to_json(doc: dict) -> str:
    """The document as JSON text (floats written with round-trip precision)."""
    return json.dumps(doc, indent=2) + "\n"


def _c(x: float) -> str:
    if not math.isfinite(x):  # pragma: no cover - coefficients are finite by construction
        raise ValueError(x)
    text = f"{x:.17g}"
    return text if re.search(r"[.eEn]", text) else text + ".0"


def _ident(name: str) -> str:
    return re.sub(r"[^0-9A-Za-z_]", "_", name)


def to_c_header(doc: dict, prefix: str = "sysid") -> str:
    """The document as a C99 header: coefficient arrays, input and command gains, and a
    reference ``<prefix>_ctl_step`` implementing the module's per-sample algorithm."""
    P = _ident(prefix)
    U = P.upper()
    spec = doc["controller"]
    lines = [
        f"/* {U}_CONTROLLER_H: discretized joint-torque controller exported by twomass-sysid.",
        f" * Controller: {doc['label']}",
        f" * Sample time {spec['sample_time']!r} s, {spec['discretization']} discretization, "
        f"command delay {spec['delay_samples']} sample(s).",
        f" * PID: kp = {spec['pid']['kp']!r} [N m/N m], ki = {spec['pid']['ki']!r} [1/s], "
        f"kd = {spec['pid']['kd']!r} [s], tau_d = {spec['pid']['tau_d']!r} [s].",
        f" * Q(s) = 1/(tau_q s + 1)^n: tau_q = {spec['dob']['tau_q']!r} [s], n = {spec['dob']['order']}.",
    ]
    if "K_n" in spec["dob"]:
        lines.append(f" * K_n = {spec['dob']['K_n']!r} [N m/rad] (torsion-angle DOB).")
    if "nominal" in spec:
        n = spec["nominal"]
        lines.append(
            f" * Nominal: J_M = {n['J_M']!r} [kg m^2], J_L = {n['J_L']!r} [kg m^2], D_M = {n['D_M']!r} [N m s/rad], "
            f"D_L = {n['D_L']!r} [N m s/rad], R = {n['R']!r} [-]."
        )
    if "parameters" in doc:
        lines.append(
            " * Source parameters: "
            + ", ".join(f"{k} = {v!r} [{UNITS.get(k, '?')}]" for k, v in doc["parameters"].items())
            + "."
        )
    if "provenance" in doc:
        pv = doc["provenance"]
        for item in pv.get("inputs", []):
            lines.append(f" * Input {item['file']}: sha256 {item['sha256']}")
        lines.append(f" * {pv.get('tool', '')} {pv.get('version', '')}, {pv.get('date', '')}: {pv.get('command', '')}")
    lines += [
        " *",
        " * Inputs of sample k: tau_ref, tau_s [N m], theta_m, theta_l [rad]; output T_M [N m].",
        " * Sections are {b0, b1, b2, 1, a1, a2}, run in direct form II transposed:",
        " *     y = b0 w + s1;  s1 = b1 w - a1 y + s2;  s2 = b2 w - a2 y;",
        " * Blocks run in the order below; " + P + "_ctl_step() is the reference per-sample algorithm",
        " * (the DOB's algebraic loop with the command of the same sample is solved exactly).",
        " */",
        f"#ifndef {U}_CONTROLLER_H",
        f"#define {U}_CONTROLLER_H",
        "",
        f"#define {U}_SAMPLE_TIME {_c(spec['sample_time'])} /* s */",
        f"#define {U}_DELAY_SAMPLES {spec['delay_samples']}",
        "",
    ]
    for b in doc["blocks"]:
        name = _ident(b["name"])
        lines.append(f"/* block {b['name']}: {b['description']} */")
        lines.append("/*   input = " + " + ".join(f"({_c(v)}) * {k}" for k, v in b["input"].items()) + " */")
        lines.append(f"#define {U}_{name.upper()}_NSEC {len(b['sections'])}")
        rows = ",\n".join(
            "    {" + ", ".join(_c(x) for x in sec["b"] + sec["a"]) + "}" for sec in b["sections"]
        )
        lines.append(f"static const double {P}_{name}_sos[{len(b['sections'])}][6] = {{\n{rows}\n}};")
        lines.append("")
    lines.append("/* command: T_M = " + " + ".join(f"({_c(v)}) * {k}" for k, v in doc["command"].items()) + " */")
    lines.append(f"/* algebraic-loop block: {doc['loop'] or 'none'} */")
    lines.append("")
    # ---- reference implementation
    lines += [
        "typedef struct {",
    ]
    for b in doc["blocks"]:
        lines.append(f"    double {_ident(b['name'])}[{len(b['sections'])}][2];")
    lines += [
        f"}} {P}_ctl_state;",
        "",
        f"static inline double {P}_sos_run(const double (*sos)[6], double (*st)[2], int n, double w, int update)",
        "{",
        "    for (int i = 0; i < n; ++i) {",
        "        double y = sos[i][0] * w + st[i][0];",
        "        if (update) {",
        "            st[i][0] = sos[i][1] * w - sos[i][4] * y + st[i][1];",
        "            st[i][1] = sos[i][2] * w - sos[i][5] * y;",
        "        }",
        "        w = y;",
        "    }",
        "    return w;",
        "}",
        "",
        f"/* One sample; zero-initialize the state (e.g. {P}_ctl_state s = {{0}};) before the first call. */",
        f"static inline double {P}_ctl_step({P}_ctl_state *s, double tau_ref, double tau_s, double theta_m, double theta_l)",
        "{",
        "    (void)tau_ref; (void)tau_s; (void)theta_m; (void)theta_l;",
        "    double acc = 0.0;",
    ]
    loop = doc["loop"]
    for b in doc["blocks"]:
        name = _ident(b["name"])
        if b["name"] == loop:
            continue
        w = " + ".join(f"({_c(v)}) * {_ident(k)}" for k, v in b["input"].items())
        lines.append(f"    double {name} = {P}_sos_run({P}_{name}_sos, s->{name}, {U}_{name.upper()}_NSEC, {w}, 1);")
        if b["name"] in doc["command"]:
            lines.append(f"    acc += ({_c(doc['command'][b['name']])}) * {name};")
    if loop is None:
        lines.append("    return acc;")
    else:
        b = next(x for x in doc["blocks"] if x["name"] == loop)
        name = _ident(loop)
        rest = " + ".join(f"({_c(v)}) * {_ident(k)}" for k, v in b["input"].items() if k != "T_M") or "0.0"
        g, c = doc["command"][loop], b["input"]["T_M"]
        lines += [
            f"    double rest = {rest};",
            f"    double y0 = {P}_sos_run({P}_{name}_sos, s->{name}, {U}_{name.upper()}_NSEC, 0.0, 0);",
            f"    const double d = {_c(b['feedthrough'])};",
            f"    double tm = (acc + ({_c(g)}) * (y0 + d * rest)) / (1.0 - ({_c(g)}) * d * ({_c(c)}));",
            f"    {P}_sos_run({P}_{name}_sos, s->{name}, {U}_{name.upper()}_NSEC, ({_c(c)}) * tm + rest, 1);",
            "    return tm;",
        ]
    lines += ["}", "", f"#endif /* {U}_CONTROLLER_H */", ""]
    return "\n".join(lines)
