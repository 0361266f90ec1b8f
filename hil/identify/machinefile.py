"""The identified machine file: ``controller/params/machine_table2.toml``'s format (the
``[inertia]`` and ``[gravity]`` polynomials, read by the controller's and the emulator's
loaders alike), each I_c term times its group's identified scale and each I_cb term times
``k_Icb`` (:func:`plant_emulator.identify.scaled_machine`), the gravity moments copied (the
excitation runs on level ground: they are not identified), and the identified friction and
hydraulics in ``[motion]`` and ``[motor]`` with ``plant_emulator/params.toml``'s key names.
Every value not identifiable from the log is the nominal one, and its comment says so."""

from __future__ import annotations

from pathlib import Path

from plant_emulator.identify import FitResult, Nominal, scaled_machine
from plant_emulator.machine import FACTORS, MachineTruth, Terms

_NAMES = {v: k for k, v in FACTORS.items()}


def _factor_text(i: int, j: int) -> str:
    return "*".join(_NAMES[k] for k in (i, j) if k != 0)


def _terms(terms: Terms) -> str:
    rows = [f"[{c!r}, \"{_factor_text(i, j)}\"]" for c, i, j in terms]
    lines, line = [], " "
    for r in rows:
        if len(line) + len(r) + 2 > 94:
            lines.append(line.rstrip())
            line = " "
        line += f" {r},"
    lines.append(line.rstrip())
    return "[\n" + "\n".join(lines) + "\n]"


def polynomials_text(m: MachineTruth, notes: tuple[str, ...] = ()) -> str:
    """``m``'s ``[inertia]`` and ``[gravity]`` sections (machine_table2.toml's format), with
    ``notes`` (comment lines) under ``[inertia]``."""
    return "\n".join([
        "[inertia]",
        *notes,
        f"I_c_1000kgm2 = {_terms(m.I_c)}",
        f"I_cb_m2 = {_terms(m.I_cb)}",
        "",
        "[gravity]",
        "# copied from the nominal model: the excitation runs on level ground",
        f"g_m_s2 = {m.g_m_s2!r}",
        f"A_1000kgm = {_terms(m.A)}",
        f"B_m = {_terms(m.B)}",
        f"cos_theta_const_1000kgm = {m.cos_const_1000kgm!r}",
        f"cos_theta_per_mL_m = {m.cos_per_mL_m!r}",
        "",
    ])


def machine_text(result: FitResult, nominal: Nominal, source: str) -> str:
    """The machine file's text for the fit ``result`` of ``source`` (a log's name)."""
    k = {n: result.value(n) for n in ("k_Ic_const", "k_Ic_q1", "k_Ic_q12", "k_Ic_q123",
                                      "k_Icb")}
    m: MachineTruth = scaled_machine(nominal.machine, k)

    def note(name: str) -> str:
        e = result.estimates[name]
        if not e.identifiable:
            return (f"# {name}: not identifiable alone from the log: {e.value:.6g} is nominal "
                    f"{e.nominal:.6g} moved only along what the log excites")
        return f"# {name}: {e.value:.6g} +- {e.std_error:.2g} (nominal {e.nominal:.6g})"

    out = [
        f"# Identified by `hil identify` from {source} (docs/identification.md).",
        "# Format: controller/params/machine_table2.toml; [motion] and [motor] use",
        "# plant_emulator/params.toml's key names. Estimates +- one standard error.",
        "",
        polynomials_text(m, tuple(note(n) for n in k)),
        "[motion]",
        note("b_c"),
        f"b_c_kNm_per_rad_s = {result.value('b_c')!r}",
        note("F_c"),
        f"F_c_kNm = {result.value('F_c')!r}",
        "",
        "[motor]",
        note("beta_e"),
        f"beta_e_bar = {result.value('beta_e')!r}",
        note("C_im"),
        f"C_im_Lmin_per_bar = {result.value('C_im')!r}",
        note("C_em"),
        f"C_em1_Lmin_per_bar = {result.value('C_em')!r}",
        f"C_em2_Lmin_per_bar = {result.value('C_em')!r}",
        "",
    ]
    return "\n".join(out)


def write_machine(path: Path | str, result: FitResult, nominal: Nominal, source: str) -> Path:
    """Write :func:`machine_text` to ``path`` atomically."""
    from hil.common.outputs import atomic_text

    return atomic_text(path, machine_text(result, nominal, source))
