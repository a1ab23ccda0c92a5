"""``spdpose batch``: many frames, with workers, resumable journals and an optional Ray engine.

Modules: :mod:`~spdpose.batch.discovery` (frame layouts, line lists), :mod:`~spdpose.batch.work`
(the per-frame work), :mod:`~spdpose.batch.journal` (``results.jsonl``, ``errors.jsonl``,
resume), :mod:`~spdpose.batch.runner` (in-process and multi-process engines),
:mod:`~spdpose.batch.ray_engine` (Ray Data). Nothing is imported here, so that worker
processes stay light until they have set their thread limits.
"""
