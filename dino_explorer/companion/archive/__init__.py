"""Archive triage: every video of a survey archive through ``replay``, on a Ray runtime.

``dino-explorer archive SOURCES... --out DIR`` (``dino_explorer.companion.archive.cli``): one result folder per
video (``task``), one catalogue of every trigger (``catalogue``) and a static review page
(``page``). Ray is imported only by ``executor`` and only when a Ray executor is built, so the
daemon and every other verb never load it.
"""
