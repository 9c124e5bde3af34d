"""Verification experiments: the renderers measured against references and closed forms.

One module per experiment (``error_analysis``: Sec. 1's edge error of Alg. 2;
``mitsuba``: the ray tracer against Mitsuba). Each builds its scenes from
``renderers.scene`` types, renders, and returns measurements; the matching
``datagen verify ...`` command prints them and writes the docs.
"""
