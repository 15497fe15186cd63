"""A user's own env, registered from a module outside mpr_ros (test_envs.py imports it in a subprocess).

A copy of Push's description under another name: everything mpr_ros does with an env must then work for
"push_copy" through the registry alone, with the same numbers as Push.
"""
import dataclasses

from mpr_ros.envs import env_spec, register

PUSH_COPY = register(dataclasses.replace(env_spec("push"), name="push_copy"))
