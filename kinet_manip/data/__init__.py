"""Episodes on disk: the MCAP contract, its writer and reader, the dataset index and the torch dataset.

Nothing here imports torch or robosuite at module level, except `data.dataset` (torch).
"""
