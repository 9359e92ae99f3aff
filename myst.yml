# Single source of truth for the book's title, authors, table of contents,
# bibliography and math macros.  book/conf.py (Sphinx, builds the HTML book)
# reads this file; scripts/validate_myst.py checks it with mystmd.
# To add a chapter, add one "- file:" line to the toc below.
version: 1
project:
  id: 3f0d6a5e-bh-optimal-control-book
  title: The Boltzmann–Hamel Equations for Optimal Control — an executable companion
  description: >-
    An executable companion to Maruskin & Bloch's paper, with the bhutils
    library: every equation is derived by code and asserted.
  authors:
    - name: The bhutils contributors
  license: MIT
  bibliography:
    - book/references.bib
  math:
    '\pa': '\partial'
    '\parsh': '\frac{\partial #1}{\partial #2}'
    '\jerk': '\jmath'
    '\PPi': '\boldsymbol{\Pi}'
    '\ve': '\varepsilon'
    '\la': '\lambda'
    '\ra': '\rightarrow'
    '\ihat': '\hat{\mathbf{e}}_x'
    '\jhat': '\hat{\mathbf{e}}_y'
    '\khat': '\hat{\mathbf{e}}_z'
  toc:
    - file: book/index.md
    - file: chapters/01-quasi-velocities.md
    - file: chapters/02-boltzmann-hamel.md
    - file: chapters/03-kinematic-optimal-control.md
    - file: chapters/04-dynamic-optimal-control.md
    - file: chapters/05-minimal-forms.md
    - file: chapters/06-beyond-the-paper.md
    - file: book/errata.md
    - file: book/api.md
    - file: book/bibliography.md
