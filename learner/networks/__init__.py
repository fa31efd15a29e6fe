"""SOS-MARL networks: observation encoder, group encoder, sequential actor, group critic, mixer, scoring.

Every network takes padded group tensors [G, K, ...] with a bool mask [G, K]
(True = a real agent), so one forward pass serves groups of every size from
every environment copy of a batch.
"""
