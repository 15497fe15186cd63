from glob import glob

from setuptools import find_packages
from setuptools import setup

package_name = 'mpr_ros'

setup(
    name=package_name,
    version='0.1.0',
    # mpr_ros (+ mpr_ros.envs, mpr_ros.learners, mpr_ros.nodes) and the top-level msg_bridge.
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        # `ros2 launch mpr_ros graph.launch.py`
        ('share/' + package_name + '/launch', sorted(glob('launch/*.launch.py'))),
        # the small checkpoints the graph ships with, one per env (mpr_ros/data/README.md: the commands)
        ('share/' + package_name + '/checkpoints', sorted(glob('mpr_ros/data/*.safetensors'))),
    ],
    # What mpr_ros and msg_bridge import at run time (gymnasium comes with pettingzoo), as ranges;
    # requirements*.txt pin the tested sets. numpy from 1.26.4, the release of Ubuntu 24.04's python3-numpy
    # that a ROS 2 Jazzy install from apt is built against (requirements-numpy126.txt, tested in CI), to 2.x
    # (requirements.txt); the rest from the tested pin. torch: on a machine without /opt/wheels, install it
    # from PyTorch's CPU index first (docs/install.md), or pip takes the CUDA build.
    install_requires=['setuptools', 'numpy>=1.26.4,<3', 'torch>=2.13.0', 'pettingzoo>=1.27.0',
                      'safetensors>=0.8.0', 'scipy>=1.17.1', 'scikit-learn>=1.9.1', 'matplotlib>=3.11.2',
                      'tqdm>=4.70.1', 'PyYAML>=6.0.4', 'mcap>=1.6.0', 'zstandard>=0.26.0', 'lz4>=4.4.5'],
    # `python -m mpr_ros.study --ray`: the release requirements-ray.txt pins (with its dependencies)
    extras_require={'ray': ['ray==2.60.0'], 'tensorboard': ['tensorboard==2.22.0']},
    # the shooter pool of 1v1 Football (mpr_ros/data/README.md: the command and seeds that made it)
    package_data={package_name: ['data/*.safetensors', 'data/README.md', 'data/football_pool/*.safetensors',
                                 'data/football_pool/*.json']},
    zip_safe=False,
    maintainer='mpr_ros maintainers',
    maintainer_email='mpr_ros@example.com',
    keywords=['ROS'],
    classifiers=[
        'Intended Audience :: Science/Research',
        'Programming Language :: Python',
        'Topic :: Scientific/Engineering :: Artificial Intelligence',
    ],
    description='Metric Policy Representations (IJCAI-22) on ROS 2 Jazzy.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'study = mpr_ros.study:main',
            'trainer_node = mpr_ros.nodes.trainer_node:main',
            'graph_monitor = mpr_ros.nodes.graph_monitor:main',
            'mpr_graph = mpr_ros.nodes.launch:main',
            'simulator_bridge = mpr_ros.nodes.simulator_bridge:main',
            'encoder_node = mpr_ros.nodes.encoder_node:main',
            'agent_node = mpr_ros.nodes.agent_node:main',
            'encoder_agent = mpr_ros.nodes.encoder_agent:main',
            'recorder = mpr_ros.nodes.recorder:main',
            'adapter_node = mpr_ros.nodes.adapter_node:main',
            'mpr_bag = msg_bridge.bag.cli:main',
        ],
    },
)
