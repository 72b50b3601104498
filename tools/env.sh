# Source me (bash): puts the venv, the ROS 2 wheels and the built workspace on the environment.
#   . tools/env.sh
_cmlf_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_cmlf_venv="$_cmlf_root/.venv"
export VIRTUAL_ENV="$_cmlf_venv"
case ":$PATH:" in *":$_cmlf_venv/bin:"*) ;; *) export PATH="$_cmlf_venv/bin:$PATH" ;; esac
case ":${AMENT_PREFIX_PATH:-}:" in *":$_cmlf_venv:"*) ;; *) export AMENT_PREFIX_PATH="$_cmlf_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;; esac
export CMLF_ROOT="$_cmlf_root"
if [ -f "$_cmlf_root/install/setup.bash" ]; then
  # colcon's scripts use unset variables; don't let a caller's `set -u` abort them
  _cmlf_u=$-; set +u
  . "$_cmlf_root/install/setup.bash"
  case $_cmlf_u in *u*) set -u ;; esac
fi
unset _cmlf_root _cmlf_venv _cmlf_u
# Keep DDS discovery on this machine (loopback) unless the user chose otherwise.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
