"""Job identity and job folders: which run wrote a folder, one run per folder at a time.

Every job of the app carries an identity, written into its ``run.json`` (at the start),
``metrics.json`` and ``error.json``:

- ``run_id``: unique per run (time, process id and 8 random hex digits);
- ``overrides``: the job's command-line overrides as Hydra records them in
  ``.hydra/overrides.yaml`` (sorted, without ``resume=...``, which does not change a result);
- ``config_hash``: a hash of the job's composed config (without ``hydra`` and ``resume``).

``torchfield-collect`` checks them against the folder's ``.hydra/overrides.yaml`` and
``.hydra/config.yaml`` (Hydra rewrites both whenever a run starts in the folder), so a
result left over from an earlier run is reported as stale instead of being taken for the
current one. Before it validates its config, a job moves the outputs of an earlier run into
``previous/<run>/`` and holds an exclusive lock on the folder (``.torchfield.lock``) until it
ends; a second run that starts in the same folder meanwhile refuses and touches nothing.

:func:`folder_status` is the one place that decides what a job folder holds: a resume
(``resume=true``) and ``torchfield-collect`` both ask it, so they cannot disagree. It returns a
:class:`Status`: the status, the reason in words, and what a resume does with the folder
(``skip`` it, ``run`` the job again, or ``keep`` it untouched). Every file it reads is read only
when it is a regular file of bounded size (:func:`torchfield.io.read_text`): a FIFO or a device
in place of a record is named, never opened.

When a job has written its last file, ``run.json`` records the SHA-256 of every file of the
result (``metrics.json``, ``result.npz``, ``estimate.nc``, the figures: :func:`record_hashes`);
:func:`folder_status` checks them, so a file altered since (bytes flipped on a disk, a file
rewritten by hand, even one that still reads) makes the job *damaged*, and a resume runs it
again.

The modules, one job each:

``identity``  run ids, normalised overrides, config hashes (:class:`JobIdentity`)
``records``   reading a job's JSON and YAML records, with what is wrong in words
``lock``      the folder's exclusive lock (:func:`folder_lock`, :class:`FolderBusy`)
``files``     what a path is, the files' SHA-256 (:func:`record_hashes`), earlier outputs
              moved aside (:func:`move_aside`), stray temporaries removed
``status``    :func:`folder_status`, :func:`job_status`, :func:`resume_decision`
"""

from .files import (
    HASHED,  # noqa: F401 -- the jobs mark their metrics.json with it
    HASHES,
    OUTPUT_NAMES,
    PREVIOUS,  # noqa: F401 -- torchfield.app.collect imports it from here
    blocked_job_folders,
    clean_stray_temporaries,
    file_sha256,
    move_aside,
    record_hashes,
    what_is,
)
from .identity import (
    IDENTITY_IGNORED,
    SWEEP_RECORD,
    JobIdentity,
    config_hash,
    config_hash_of_file,
    new_run_id,
    normalise_overrides,
    same_overrides,
    semantic_overrides,
)
from .lock import LOCK_NAME, FolderBusy, folder_lock
from .records import read_json_object, read_yaml
from .status import (
    ACTIONS,
    STATUSES,
    Status,
    _npz_run_id,  # noqa: F401 -- torchfield.app.collect imports it from here
    folder_status,
    job_status,
    resume_decision,
)

__all__ = [
    "ACTIONS",
    "HASHES",
    "IDENTITY_IGNORED",
    "LOCK_NAME",
    "OUTPUT_NAMES",
    "STATUSES",
    "SWEEP_RECORD",
    "FolderBusy",
    "JobIdentity",
    "Status",
    "blocked_job_folders",
    "clean_stray_temporaries",
    "config_hash",
    "config_hash_of_file",
    "file_sha256",
    "folder_lock",
    "folder_status",
    "job_status",
    "move_aside",
    "new_run_id",
    "normalise_overrides",
    "read_json_object",
    "read_yaml",
    "record_hashes",
    "resume_decision",
    "same_overrides",
    "semantic_overrides",
    "what_is",
]
