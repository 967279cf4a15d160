"""Shift-force controller for the synchronizer simulation node.

``laws`` (closed-loop profiles), ``campaign`` (campaign files and their schema) and
``summary`` (per-run results) are pure Python; ``sim_client`` and ``runner`` use rclpy
(recording goes through :mod:`synchro_bag.recorder`).
Entry point: ``synchro-controller --campaign FILE`` (:func:`synchro_controller.cli.main`).
"""
__version__ = "0.1.0"
