"""mitas: episode format, windowing, simulated rig and MiTaS models for tactile imitation learning.

``import mitas_data`` is light: it pulls in neither torch nor rerun. Import the submodules you need
(``mitas_data.episode``, ``mitas_data.sim``, ``mitas_data.model``, ...).
"""

__version__ = "0.1.0"
