"""
Results of an episode: the record the demo fills, the paper's Figure 12 and an animation.

``episode`` (EpisodeRecord: streams appended while the episode runs, saved as one .npz, and its
summary), ``figures`` (Figure 12 (a)-(g) as PNG files, matplotlib Agg) and ``animation`` (the
episode re-rendered from the simulator as a GIF). No ROS here: the demo node converts messages
to arrays and appends them.
"""
