"""The seed paper's experiments at a scale this machine can run (`python -m kinet_manip.evaluate`).

scales.py    tiny / small / paper: how much data, training and MPC each experiment gets
work.py      the resumable units: datasets, training runs, test scores, MPC runs, each skipped once done
tables.py    Table 1, Table 2, Figures 3(a), 3(b) and 6 from those units: JSON, markdown, PNG
paper.py     the paper's own numbers, printed beside ours
"""
