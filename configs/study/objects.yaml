# Beyond the paper: the objects of reference/setup.md (jaxtoss.flight.OBJECTS): which of them
# the shipped throwing map and tossable workspace cover, and how well they toss.
#   python experiments/study.py -m +study=objects \
#     study.object=paper_box,sim_box,small_box,open_box,bottles_pack
defaults:
  - schema
  - _self_
name: objects
title: the objects of setup.md with the shipped models
object: paper_box
