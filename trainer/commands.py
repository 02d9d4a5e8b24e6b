"""Command handlers of the learning room."""

from __future__ import annotations

from hil_sim.benchmark import run_protocol
from hil_sim.commands import report, spec_from_args
from hil_sim.templates import resolve

from .teacher import SpringTeacher


def cmd_teacher(args) -> int:
    templates = resolve(args.shape, args.n)
    spec = spec_from_args(args)
    teacher = SpringTeacher(args.variant)
    results = run_protocol(teacher, templates, spec)
    report(args, results, spec, teacher.name)
    return 0
