"""Numbers and counts worded for people, the same way on the command line and in the browser.

Three significant digits are what a person compares; more is noise ("2.595720471000277 s"), and an
uncertainty rounded to the value's own decimals can read as none at all ("121.6 ± 0.0 cm").
"""

from __future__ import annotations

import math


def plural(count: int, noun: str, many: str | None = None) -> str:
    """The count and its noun, singular for exactly one: "1 window", "2 windows" (many: an irregular plural)."""
    return f"{count} {noun if count == 1 else many or noun + 's'}"


def figure(value: float, digits: int = 3) -> str:
    """A number to `digits` significant digits without rounding its whole part (12346, 305, 2.6, 0.00123);
    trailing zeros dropped."""
    value = float(value)
    if not math.isfinite(value):
        return str(value)
    if value == 0:
        return "0"
    whole = math.floor(math.log10(abs(value))) + 1  # digits before the point (<= 0 for 0.0x)
    text = f"{value:.{max(digits - whole, 0)}f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def fixed(value: float, decimals: int = 1) -> str:
    """A number to a fixed number of decimals, for readouts whose digits should not jump; never "-0.0" (a
    coordinate a hair below zero reads as zero)."""
    text = f"{float(value):.{decimals}f}"
    return text[1:] if text.startswith("-") and not text.strip("-0.") else text


def duration(seconds: float) -> str:
    """A time span: "2.6 s", "4 min 05 s", "1 h 02 min"."""
    seconds = float(seconds)
    if not math.isfinite(seconds) or abs(seconds) < 60:
        return f"{figure(seconds)} s"
    total, sign = round(abs(seconds)), "-" if seconds < 0 else ""
    if total < 3600:
        return f"{sign}{total // 60} min {total % 60:02d} s"
    hours, minutes = divmod(round(total / 60), 60)
    return f"{sign}{hours} h {minutes:02d} min"


def percent(share: float) -> str:
    """A share of one as a percentage: 0.953 -> "95.3%"."""
    return f"{figure(100 * float(share))}%"


def plus_minus(value: float, sigma: float, unit: str, decimals: int = 1) -> str:
    """A value and its uncertainty, the uncertainty to its first significant digit so a small one does not
    read as zero: "121.6 ± 0.04 cm" (the value to `decimals`)."""
    sigma = abs(float(sigma))
    places = decimals if sigma == 0 or not math.isfinite(sigma) else max(decimals, -math.floor(math.log10(sigma)))
    return f"{value:.{decimals}f} ± {sigma:.{places}f} {unit}"
