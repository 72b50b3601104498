"""Text table of the published belief: one row per step, `mean ± std` per property.

Used by `belief_report` (a recorded stream) and `watch` (the live topic), so both print the
same columns. Values are shown in SI units except stiffness, which reads better in kPa:

    step  obs     shape [class]          size [m]  ...
       0  VT        2.31 ± 1.2       0.151 ± 0.012  ...

`obs` says which modalities the filter fused at that step (V visual, T tactile, - none).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

# Display scale per unit: stiffness in kPa reads better than in Pa.
DISPLAY = {"Pa": (1e-3, "kPa")}
MIN_WIDTH = 16


def format_value(value: float, unit: str) -> str:
    """`value` (SI) in its display unit, 3 significant digits."""
    scale, _ = DISPLAY.get(unit, (1.0, unit))
    return f"{value * scale:.3g}"


def column_title(name: str, unit: str) -> str:
    """'name [display unit]', e.g. 'stiffness [kPa]'."""
    return f"{name} [{DISPLAY.get(unit, (1.0, unit))[1]}]"


@dataclass(frozen=True)
class BeliefTable:
    """Fixed-width rows for properties `names` with SI `units` (one entry per property)."""

    names: tuple[str, ...]
    units: tuple[str, ...]

    @property
    def width(self) -> int:
        return max(MIN_WIDTH, *(len(column_title(n, u)) for n, u in zip(self.names, self.units)))

    def header(self) -> str:
        """The column titles."""
        w = self.width
        return "step  obs  " + "  ".join(column_title(n, u).rjust(w) for n, u in zip(self.names, self.units))

    def row(self, step: int, visual: bool, tactile: bool, means: Sequence[float], stds: Sequence[float]) -> str:
        """One step: `mean ± std` per property, in the order of `names`."""
        if len(means) != len(self.names) or len(stds) != len(self.names):
            raise ValueError(f"step {step}: {len(means)} means and {len(stds)} stds for {len(self.names)} properties")
        w = self.width
        obs = ("V" if visual else "-") + ("T" if tactile else "-")
        cells = [f"{format_value(m, u)} ± {format_value(s, u)}" for m, s, u in zip(means, stds, self.units)]
        return f"{int(step):4d}  {obs:3s}  " + "  ".join(c.rjust(w) for c in cells)


class LiveBeliefPrinter:
    """Turns a stream of beliefs into the lines `watch` prints.

    A header (model and column titles) comes before the first belief, and again whenever the
    model, the property set or the episode changes; a new episode is a step that does not
    follow the previous one (the filter restarts at step 0).
    """

    def __init__(self) -> None:
        self._table: BeliefTable | None = None
        self._model = ""
        self._last_step: int | None = None
        self.episodes = 0
        self.beliefs = 0

    def lines(self, step: int, model_id: str, names: Sequence[str], units: Sequence[str], means: Sequence[float],
              stds: Sequence[float], visual: bool, tactile: bool) -> list[str]:
        """The lines to print for one belief (a header first where one is due)."""
        out: list[str] = []
        names, units = tuple(names), tuple(units)
        new_table = self._table is None or self._table.names != names or self._table.units != units
        new_episode = self._last_step is None or step <= self._last_step
        if new_table or new_episode or model_id != self._model:
            if new_episode:
                self.episodes += 1
            self._table = BeliefTable(names, units)
            self._model = model_id
            if self.beliefs:
                out.append("")
            out.append(f"episode {self.episodes}, model {model_id or '?'}")
            out.append(self._table.header())
        self._last_step = int(step)
        self.beliefs += 1
        out.append(self._table.row(step, visual, tactile, means, stds))
        return out
