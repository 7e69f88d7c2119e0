"""Layer ``apps`` (docs/design.md §4): the main jobs that chain the layers below: ``mpcq bench`` and
the one timing harness of every benchmark (:mod:`mpcq.apps.bench`), the generate → train → evaluate
pipelines (:mod:`~mpcq.apps.pipeline`), the paper's reproduction (:mod:`~mpcq.apps.reproduce`) and
the default paths (:mod:`~mpcq.apps.paths`)."""
