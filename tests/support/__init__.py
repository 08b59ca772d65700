"""What several test files share and that is no fixture: rigs, peers, oracles and readers, each a plain module.

Importable as ``support.<module>`` because pytest puts ``tests/`` (the folder of ``tests/conftest.py``,
which has no ``__init__.py``) on ``sys.path``; test files import from here, never from each other.
"""
