"""Small example components: a tour of the component model, used by the toy deployment and the tests."""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np

from fsw.component import CommandRefused, Component, Input, Output, Overflow, Telemetry, command
from fsw.context import StepContext
from fsw.messages import Message
from fsw.msgs.core import Severity
from fsw.msgs.foxglove import Time
from fsw.msgs.sensors import Image
from fsw.params import Params


class Sample(Message, frozen=True, kw_only=True):
    """A scalar sample."""

    value: float


class CounterParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    increment: Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)] = 1.0
    noise: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.0


class ResetArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    value: Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)] = 0.0


class Counter(Component):
    """Counts up by `increment` per step, plus seeded noise."""

    rate_group = "fast"
    params_type = CounterParams
    count = Output(Sample)
    value_tlm = Telemetry(float, doc="current count")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        self.value = 0.0

    def step(self, ctx: StepContext) -> None:
        p = ctx.params
        assert isinstance(p, CounterParams)
        self.value += p.increment + (ctx.rng.normal(0.0, p.noise) if p.noise else 0.0)
        ctx.emit(self.count, Sample(value=self.value))
        ctx.tlm(self.value_tlm, self.value)

    @command("RESET", ResetArgs)
    def reset_count(self, ctx: StepContext, args: ResetArgs) -> str:
        if args.value > 1e5:
            raise CommandRefused("reset value above 1e5 is refused in this mode")
        self.value = args.value
        return f"count reset to {args.value}"


class Integrator(Component):
    """Integrates every sample queued since its last step (shows `ctx.new`)."""

    rate_group = "slow"
    samples = Input(Sample, depth=100, overflow=Overflow.KEEP_ALL)
    total = Output(Sample)
    received = Telemetry(int, doc="samples taken this step")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        self.sum = 0.0

    def step(self, ctx: StepContext) -> None:
        batch = ctx.new(self.samples)
        self.sum += sum(s.value for s in batch) * ctx.dt / max(len(batch), 1)
        ctx.emit(self.total, Sample(value=self.sum))
        ctx.tlm(self.received, len(batch))


class ThresholdParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    limit: Annotated[float, msgspec.Meta(gt=0.0)] = 50.0


class ThresholdMonitor(Component):
    """Raises a WARNING_HI event when the latest sample exceeds `limit` (shows `ctx.latest`, events)."""

    rate_group = "slow"
    params_type = ThresholdParams
    sample = Input(Sample)
    over = Telemetry(bool)

    def step(self, ctx: StepContext) -> None:
        s = ctx.latest(self.sample)
        p = ctx.params
        assert isinstance(p, ThresholdParams)
        over = s is not None and s.value > p.limit
        if over and s is not None:
            ctx.event(Severity.WARNING_HI, "over_limit", f"sample {s.value:.2f} over limit {p.limit}",
                      value=s.value)
        ctx.tlm(self.over, over)


class ImageSourceParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    width: Annotated[int, msgspec.Meta(ge=8, le=4096)] = 64
    height: Annotated[int, msgspec.Meta(ge=8, le=4096)] = 64


class ImageSource(Component):
    """Publishes seeded noise images (exercises the image path of the recorder)."""

    rate_group = "slow"
    params_type = ImageSourceParams
    image = Output(Image)

    def step(self, ctx: StepContext) -> None:
        p = ctx.params
        assert isinstance(p, ImageSourceParams)
        data = ctx.rng.integers(0, 256, size=(p.height, p.width), dtype=np.uint8)
        ctx.emit(self.image, Image(timestamp=Time.from_ns(ctx.time_ns), camera=self.name, frame_id=self.name,
                                   width=p.width, height=p.height, data=data, frame_index=ctx.tick))
