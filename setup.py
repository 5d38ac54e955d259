from glob import glob

from setuptools import find_packages
from setuptools import setup

package_name = 'lie_regulator_ros'


# The single list of executables; test/test_colcon_layout.py reads it from this file.
CONSOLE_SCRIPTS = [
    'exosystem_node = lie_regulator_ros.nodes.exosystem_node:main',
    'plant_node = lie_regulator_ros.nodes.plant_node:main',
    'regulator_node = lie_regulator_ros.nodes.regulator_node:main',
    'direction_sensor_node = lie_regulator_ros.nodes.direction_sensor_node:main',
    'closed_loop_node = lie_regulator_ros.nodes.closed_loop_node:main',
    'recorder_node = lie_regulator_ros.nodes.recorder_node:main',
    'lie-regulator = lie_regulator_ros.cli:main',
]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages',
            ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.py'))),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='lie_regulator_ros maintainers',
    maintainer_email='maintainers@users.noreply.lieregulatorros.example',
    keywords=['ROS'],
    classifiers=[
        'Intended Audience :: Developers',
        'License :: OSI Approved :: Apache Software License',
        'Programming Language :: Python',
        'Topic :: Scientific/Engineering',
    ],
    description=(
        'Output regulation on matrix Lie groups (de Marco, Marconi, Hamel, Mahony): '
        'exosystem, plant and regulator nodes, MCAP recorder and simulator CLI.'
    ),
    license='Apache-2.0',
    python_requires='>=3.11',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': CONSOLE_SCRIPTS,
    },
)
