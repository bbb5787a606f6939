"""forgerl: learned process control for hot forging of TNM-B1 (README).

Docstrings cite the project's specification as "SPEC §N"; the sections and the numbers they fix are summarised
in the README under "Specification (SPEC §1–§8)", so the references resolve inside the repository.
"""
