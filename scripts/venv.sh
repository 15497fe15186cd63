# shellcheck shell=bash
# Source me (from any cwd): `source scripts/venv.sh`. Used by scripts/demo, scripts/test and .ci/run.
#
# Creates or reuses $REPO/.venv and puts it first on PATH. Two stamp files inside .venv keep this fast
# (a few milliseconds) and idempotent when the venv is current:
#   .venv/.mpr_ros-requirements.sha256  sha256 of requirements.txt; `pip install -r` runs only when it changed.
#   .venv/.mpr_ros-package.sha256       sha256 of setup.py, setup.cfg and the list of top-level packages;
#                                       `pip install --no-deps -e .` runs only when it changed (or after a
#                                       requirements reinstall).
#   .venv/.mpr_ros-EXTRA.sha256         sha256 of requirements-EXTRA.txt, for each extra that MPR_EXTRAS names
#                                       (MPR_EXTRAS=ray source scripts/venv.sh).
# A stamp is written only after its install succeeded, so an interrupted install is retried next time.
#
# MPR_VENV=NAME picks a second pinned venv, $REPO/.venv-NAME from requirements-NAME.txt (its stamp covers the
# files that one names with -r too): MPR_VENV=numpy126 is numpy 1.26.4, the set of a ROS 2 Jazzy install from
# apt (requirements-jazzy-apt.txt), in which CI runs the unit tests (`MPR_VENV=numpy126 scripts/test --fast`).
#
# Why an editable install (and not PYTHONPATH=$REPO): the `study` entry point lands on PATH, mpr_ros and
# msg_bridge import from any cwd, and code edits need no reinstall (setuptools' editable finder maps the two
# package directories, so new modules and subpackages are picked up); only packaging edits do, which the
# second stamp catches. It stays out of the way of colcon's layout: a sourced colcon install/setup.bash puts
# install/.../site-packages on PYTHONPATH, which is searched before the editable finder, so the built copy wins.
# setuptools' editable mode does not install data_files, so the ament index entries that colcon would install
# are made here as symlinks into the repo (as `colcon build --symlink-install` would): with
# AMENT_PREFIX_PATH=.venv, get_package_share_directory('mpr_ros') resolves and share/mpr_ros/config and
# share/mpr_ros/launch follow config/ and launch/ live.

_mpr_venv_main() {
    local repo venv req req_name req_sum pkg_sum lock_fd
    repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)" || return 1
    venv="$repo/.venv${MPR_VENV:+-$MPR_VENV}"
    req_name="requirements${MPR_VENV:+-$MPR_VENV}.txt"
    req="$repo/$req_name"
    if [ ! -f "$req" ]; then
        echo "venv.sh: MPR_VENV=$MPR_VENV names no requirements file: $req does not exist" >&2
        return 1
    fi

    _mpr_sha() { sha256sum | cut -d' ' -f1; }
    _mpr_pkg_sum() {
        (
            cd "$repo" || exit 1
            cat setup.py setup.cfg
            # a new top-level package needs a reinstall for the editable finder to map it
            for d in */__init__.py; do printf '%s\n' "$d"; done
        ) | _mpr_sha
    }

    # A venv without pip is what `python3 -m venv` leaves behind when Debian's python3-venv is missing:
    # made again, not reused. Checked only before the first install (no stamp yet), to keep the fast path fast.
    if [ ! -x "$venv/bin/python" ] || { [ ! -e "$venv/.mpr_ros-requirements.sha256" ] \
            && ! "$venv/bin/python" -c 'import pip' 2>/dev/null; }; then
        if ! python3 -c 'import ensurepip' 2>/dev/null && command -v apt-get >/dev/null; then
            # Debian's python3 ships venv without ensurepip; python3-venv adds it (as football-install
            # installs its build packages: as root, or through sudo).
            local sudo=""
            [ "$(id -u)" -eq 0 ] || sudo=sudo
            echo "venv.sh: python3 has no ensurepip: $sudo apt-get install python3-venv" >&2
            { $sudo apt-get update -q && DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -q \
                --no-install-recommends python3-venv; } >&2 || true
        fi
        echo "venv.sh: creating $venv" >&2
        if ! python3 -m venv --clear "$venv"; then
            echo "venv.sh: 'python3 -m venv' failed; on Debian/Ubuntu: apt-get install python3-venv" >&2
            return 1
        fi
    fi

    # the requirements file and those it names with `-r` (paths relative to the repo, as pip reads them here)
    req_sum="$(cd "$repo" && cat "$req_name" $(sed -n 's/^-r[[:space:]]*//p' "$req_name") | _mpr_sha)" \
        || return 1
    pkg_sum="$(_mpr_pkg_sum)" || return 1
    if [ "$(cat "$venv/.mpr_ros-requirements.sha256" 2>/dev/null)" != "$req_sum" ] \
        || [ "$(cat "$venv/.mpr_ros-package.sha256" 2>/dev/null)" != "$pkg_sum" ]; then
        # Serialize parallel bootstraps (two scripts/test runs on a fresh checkout).
        exec {lock_fd}>"$venv/.mpr_ros.lock"
        command -v flock >/dev/null && flock "$lock_fd"
        if [ "$(cat "$venv/.mpr_ros-requirements.sha256" 2>/dev/null)" != "$req_sum" ]; then
            echo "venv.sh: $req_name changed, installing it into $venv (first time: a few minutes)" >&2
            if ! (cd "$repo" && "$venv/bin/python" -m pip install -q -r "$req_name"); then
                exec {lock_fd}>&-
                echo "venv.sh: pip install -r $req_name failed" >&2
                return 1
            fi
            echo "$req_sum" > "$venv/.mpr_ros-requirements.sha256"
            rm -f "$venv/.mpr_ros-package.sha256"  # deps changed: redo the editable install too
        fi
        if [ "$(cat "$venv/.mpr_ros-package.sha256" 2>/dev/null)" != "$pkg_sum" ]; then
            echo "venv.sh: packaging files changed, pip install --no-deps -e $repo" >&2
            if ! (cd "$repo" && "$venv/bin/python" -m pip install -q --no-deps --no-build-isolation -e .); then
                exec {lock_fd}>&-
                echo "venv.sh: editable install of mpr_ros failed" >&2
                return 1
            fi
            echo "$pkg_sum" > "$venv/.mpr_ros-package.sha256"
        fi
        exec {lock_fd}>&-
    fi
    # The extras MPR_EXTRAS names (space-separated; "ray": requirements-ray.txt), each on top of the rest and
    # with its own stamp, .venv/.mpr_ros-EXTRA.sha256. The football extra builds an engine: its own script,
    # scripts/football-install.
    local extra extra_sum extra_stamp
    for extra in ${MPR_EXTRAS:-}; do
        extra_sum="$(_mpr_sha < "$repo/requirements-$extra.txt")" || return 1
        extra_stamp="$venv/.mpr_ros-$extra.sha256"
        [ "$(cat "$extra_stamp" 2>/dev/null)" = "$extra_sum" ] && continue
        echo "venv.sh: installing the $extra extra (requirements-$extra.txt) into $venv" >&2
        # under the bootstrap lock, released when the subshell ends
        if ! (command -v flock >/dev/null && flock 9
              "$venv/bin/python" -m pip install -q -r "$repo/requirements-$extra.txt") 9>"$venv/.mpr_ros.lock"; then
            echo "venv.sh: pip install -r requirements-$extra.txt failed" >&2
            return 1
        fi
        echo "$extra_sum" > "$extra_stamp"
    done
    unset -f _mpr_sha _mpr_pkg_sum

    # The ament index entries of the package in the venv prefix (cheap, idempotent, every time).
    mkdir -p "$venv/share/ament_index/resource_index/packages" "$venv/share/mpr_ros" "$venv/lib/mpr_ros" \
        || return 1
    [ -e "$venv/share/ament_index/resource_index/packages/mpr_ros" ] \
        || : > "$venv/share/ament_index/resource_index/packages/mpr_ros"
    ln -sfn "$repo/package.xml" "$venv/share/mpr_ros/package.xml"
    [ -d "$repo/config" ] && ln -sfn "$repo/config" "$venv/share/mpr_ros/config"
    [ -d "$repo/launch" ] && ln -sfn "$repo/launch" "$venv/share/mpr_ros/launch"
    [ -e "$venv/bin/study" ] && ln -sfn ../../bin/study "$venv/lib/mpr_ros/study"

    export VIRTUAL_ENV="$venv"
    case ":$PATH:" in
        *":$venv/bin:"*) ;;
        *) export PATH="$venv/bin:$PATH" ;;
    esac
    # The package's executables (mpr_graph, trainer_node, the nodes) go where `ros2 run` looks for them,
    # lib/mpr_ros (setup.cfg's script_dir), not bin/: on PATH too, so the README's commands run as written.
    case ":$PATH:" in
        *":$venv/lib/mpr_ros:"*) ;;
        *) export PATH="$PATH:$venv/lib/mpr_ros" ;;
    esac
    # The ROS wheels do not set AMENT_PREFIX_PATH; ament_index_python raises without it.
    case ":${AMENT_PREFIX_PATH:-}:" in
        *":$venv:"*) ;;
        *) export AMENT_PREFIX_PATH="$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
    esac
    # Keep DDS discovery on this machine unless the caller chose otherwise.
    export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
    export MPR_ROS_REPO="$repo"
}

_mpr_venv_main || { unset -f _mpr_venv_main; return 1 2>/dev/null || exit 1; }
unset -f _mpr_venv_main
