"""The deployed policy: what it observes, its networks, its checkpoints, its systems.

``observation`` and ``blocks`` are torch-free; ``networks``, ``checkpoint``, ``system`` and
``dqn`` load torch. Nothing is imported here, so importing one module loads only what it needs.
"""
