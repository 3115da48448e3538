"""Many demonstrations: a dataset folder, batch processing on Ray, summaries, generalisation (GMM/GMR),
DeepClaw-style phase statistics, the HTML report and the LeRobot export.

Modules: :mod:`~studio.dataset.folder` (what a dataset is), :mod:`~studio.dataset.batch` (one demo's job),
:mod:`~studio.dataset.runner` (Ray), :mod:`~studio.dataset.summary`, :mod:`~studio.dataset.generalize`,
:mod:`~studio.dataset.phases`, :mod:`~studio.dataset.stats`, :mod:`~studio.dataset.report`,
:mod:`~studio.dataset.lerobot`.
"""

from studio.dataset.folder import Dataset, DatasetError, Demo, scan_dataset

__all__ = ["Dataset", "DatasetError", "Demo", "scan_dataset"]
