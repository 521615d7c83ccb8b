"""Monte Carlo: all realisations of the chain and the filter in one compiled program.

Enters: a validated study (:mod:`tacmc.schema`), a number of realisations and a seed.
Leaves: decimated histories (or a streamed summary) of estimation error, filter σ and NEES
per realisation as NumPy arrays — :mod:`engine` (the program and its host loop),
:mod:`batch` (realisation keys and index-aligned blocks), :mod:`programs` (numbers as
arguments of the compiled programs), :mod:`study` (validation of a study cell).
"""
