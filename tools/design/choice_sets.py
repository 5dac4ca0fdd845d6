"""The names of the design choice sets (light, for parsers that must not load the design stack):
"reference" (the defaults), "thesis" (the thesis's own ω0, q and S_y) and "settling" (the
reference plus noise on the fin-command integrators); their values are `point`'s."""

CHOICE_SETS = ("reference", "thesis", "settling")
