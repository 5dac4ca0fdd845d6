"""The names of the design choice sets (light, for parsers that must not load the design stack):
"reference" (the defaults, with the firmware's pitch loop), "thesis" (the thesis's own ω0, q and
S_y), "settling" (the reference procedure without the pitch loop, plus noise on the fin-command
integrators) and "no-pitch-loop" (the reference procedure without the pitch loop: the
thesis's structure, on which the slow-mode studies of docs/reference-designs.md are made); their
values are `point`'s."""

NO_PITCH_LOOP = "no-pitch-loop"
CHOICE_SETS = ("reference", "thesis", "settling", NO_PITCH_LOOP)
