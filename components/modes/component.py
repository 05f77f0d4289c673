"""ModeManager: the rover's operation mode (seed paper Table 1), its navigation, and the designations.

Publishes `/fsw/mode` (ModeChange: mode, previous, cause, navigation) at start and at every change, and
`/fsw/functions` (ModeFunctions: the functionalities the mode runs, the goal and target) with every
change and each `functions_period_s`. The mode changes only by command (`modes.SET_MODE mode=...`),
refused with the unmet precondition named: a designated target for science_target_reaching, a goal for
long_range_traverse, and no change while FDIR holds the rover (stop_requested on `/fdir/response`).
Navigation follows FDIR: "of_only" while its winning response says so (stereo camera failure), back to
"stereo" when that clears, each switch a ModeChange whose cause quotes FDIR (FDIR itself never names a
navigation whose components are failed or hung, see `fdir.engine`). Rate group: ctrl (10 Hz).

Parameters are live: a changed `goal` or `target` (SET_PARAM) replaces the designation and is published
at once, a changed `functions_period_s` reschedules the next `/fsw/functions`; `initial_mode` is
restart-only (it is the mode at start).
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec

from components.modes.messages import ModeFunctions
from components.modes.table import MODES, ModeName, functions_of, precondition_failure
from fsw.component import CommandRefused, Component, Input, Output, Telemetry, command
from fsw.context import StepContext
from fsw.msgs.core import Severity
from fsw.msgs.fdir import FdirResponse
from fsw.msgs.foxglove import Time
from fsw.msgs.mission import ModeChange
from fsw.params import RESTART_ONLY, Params


class ModesParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`initial_mode`; the operator's designations `goal` = (x, y, tolerance_m) and `target` = (x, y)
    in the world frame (None = not designated); `functions_period_s` between `/fsw/functions` repeats."""

    initial_mode: Annotated[ModeName, RESTART_ONLY] = "direct_control"
    goal: tuple[float, float, float] | None = None
    target: tuple[float, float] | None = None
    functions_period_s: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 1.0


class SetModeArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    mode: str


class SetGoalArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    x: float
    y: float
    tolerance_m: Annotated[float, msgspec.Meta(gt=0.0, le=50.0)] = 0.5


class DesignateTargetArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    x: float
    y: float


class ModeManager(Component):
    """Operation mode, navigation (stereo / of_only) and designations. Rate group: ctrl."""

    rate_group = "ctrl"
    params_type = ModesParams

    fdir = Input(FdirResponse, required=False, doc="/fdir/response: stop_requested and navigation")

    mode = Output(ModeChange, topic="/fsw/mode")
    functions = Output(ModeFunctions, topic="/fsw/functions")

    current = Telemetry(str, doc="operation mode")
    navigation = Telemetry(str, doc="stereo or of_only")
    changes = Telemetry(int, doc="mode or navigation changes since start")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        assert isinstance(params, ModesParams)
        self.p = params
        self.goal = params.goal
        self.target = params.target
        problem = precondition_failure(params.initial_mode, has_goal=self.goal is not None,
                                       has_target=self.target is not None)
        if problem:
            raise ValueError(f"component '{name}': parameter 'initial_mode' = {params.initial_mode!r}: {problem}")
        self.current_mode: str = params.initial_mode
        self.current_navigation = "stereo"
        self.change_count = 0
        self.started = False
        self.next_functions_t = math.inf
        self.last_functions_t = -math.inf
        self.fdir_stop = ""

    def step(self, ctx: StepContext) -> None:
        self._take_params(ctx)
        if not self.started:
            self.started = True
            self._publish(ctx, previous="", cause="initial mode (parameter initial_mode)")
        self._follow_fdir(ctx)
        if ctx.t >= self.next_functions_t:
            self._publish_functions(ctx)
        ctx.tlm(self.current, self.current_mode)
        ctx.tlm(self.navigation, self.current_navigation)
        ctx.tlm(self.changes, self.change_count)

    def _take_params(self, ctx: StepContext) -> None:
        """Live parameters: apply a set changed by SET_PARAM before this step runs."""
        p = ctx.params
        assert isinstance(p, ModesParams)
        old, self.p = self.p, p
        if p is old:
            return
        designations = p.goal != old.goal or p.target != old.target
        if p.goal != old.goal:
            self.goal = p.goal
        if p.target != old.target:
            self.target = p.target
        if p.functions_period_s != old.functions_period_s and self.started:
            self.next_functions_t = self.last_functions_t + p.functions_period_s
        if designations and self.started:
            self._publish_functions(ctx)

    def _follow_fdir(self, ctx: StepContext) -> None:
        """Track FDIR's hold (for the preconditions) and switch navigation as its response says."""
        response = ctx.latest(self.fdir)
        if response is None:
            return
        self.fdir_stop = (f"{response.response}: {response.fault_kind or response.actionpoint}"
                          + (f" ({response.cause})" if response.cause else "")) if response.stop_requested else ""
        wanted = response.navigation if response.navigation in ("stereo", "of_only") else "stereo"
        if wanted == self.current_navigation:
            return
        self.current_navigation = wanted
        self.change_count += 1
        if wanted == "of_only":
            cause = (f"navigation of_only: FDIR {response.response} on {response.fault_kind or response.actionpoint}"
                     + (f" ({response.cause})" if response.cause else ""))
        elif any(a.target == "degrade" for a in response.active):
            cause = (f"navigation stereo: FDIR keeps stereo although a degrade is active; winning response "
                     f"{response.response} ({response.actionpoint}: {response.cause})")
        else:
            cause = "navigation stereo: FDIR degrade response cleared"
        ctx.event(Severity.WARNING_HI if wanted == "of_only" else Severity.ACTIVITY_HI, "navigation_changed", cause,
                  navigation=wanted)
        self._publish(ctx, previous=self.current_mode, cause=cause)

    def _publish(self, ctx: StepContext, *, previous: str, cause: str) -> None:
        ctx.emit(self.mode, ModeChange(timestamp=Time.from_ns(ctx.time_ns), mode=self.current_mode, previous=previous,
                                       cause=cause, navigation=self.current_navigation))
        self._publish_functions(ctx)

    def _publish_functions(self, ctx: StepContext) -> None:
        ctx.emit(self.functions, ModeFunctions(timestamp=Time.from_ns(ctx.time_ns), mode=self.current_mode,
                                               navigation=self.current_navigation,
                                               functions=functions_of(self.current_mode), goal=self.goal,
                                               target=self.target))
        self.last_functions_t = ctx.t
        self.next_functions_t = ctx.t + self.p.functions_period_s

    @command("SET_MODE", SetModeArgs)
    def set_mode(self, ctx: StepContext, args: SetModeArgs) -> str:
        """Change the operation mode if its preconditions hold."""
        if args.mode not in MODES:
            raise CommandRefused(f"unknown operation mode {args.mode!r} (known: {', '.join(MODES)})")
        if args.mode == self.current_mode:
            return f"already in {args.mode}"
        self._follow_fdir(ctx)
        problem = precondition_failure(args.mode, has_goal=self.goal is not None, has_target=self.target is not None,
                                       fdir_stop=self.fdir_stop)
        if problem:
            ctx.event(Severity.WARNING_LO, "mode_refused", f"mode {args.mode} refused: {problem}", mode=args.mode)
            raise CommandRefused(problem)
        previous, self.current_mode = self.current_mode, args.mode
        self.change_count += 1
        cause = f"command {self.name}.SET_MODE"
        ctx.event(Severity.ACTIVITY_HI, "mode_changed", f"mode {previous} -> {args.mode} ({cause})", mode=args.mode,
                  previous=previous)
        self._publish(ctx, previous=previous, cause=cause)
        return f"mode {previous} -> {args.mode}"

    @command("SET_GOAL", SetGoalArgs)
    def set_goal(self, ctx: StepContext, args: SetGoalArgs) -> str:
        """Designate the goal (world x, y and its tolerance)."""
        if not (math.isfinite(args.x) and math.isfinite(args.y)):
            raise CommandRefused(f"goal must be finite, got ({args.x}, {args.y})")
        self.goal = (args.x, args.y, args.tolerance_m)
        self._publish_functions(ctx)
        return f"goal ({args.x:.2f}, {args.y:.2f}) +/- {args.tolerance_m:.2f} m"

    @command("DESIGNATE_TARGET", DesignateTargetArgs)
    def designate_target(self, ctx: StepContext, args: DesignateTargetArgs) -> str:
        """Designate the science target (world x, y)."""
        if not (math.isfinite(args.x) and math.isfinite(args.y)):
            raise CommandRefused(f"target must be finite, got ({args.x}, {args.y})")
        self.target = (args.x, args.y)
        self._publish_functions(ctx)
        return f"target ({args.x:.2f}, {args.y:.2f})"
