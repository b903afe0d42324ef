"""Packaging for frontier_tree_explorer (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'frontier_tree_explorer'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={PACKAGE: ['maps/*.yaml', 'maps/*.pgm', 'py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*.yaml')),
        (f'share/{PACKAGE}/maps', glob(f'{PACKAGE}/maps/*.yaml') + glob(f'{PACKAGE}/maps/*.pgm')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='frontier_tree_explorer developers',
    maintainer_email='dev@frontier-tree-explorer.invalid',
    description='Local map-based exploration with a frontier tree and a modified BFS.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            f'explorer = {PACKAGE}.ros.explorer_node:main',
            f'fake_robot = {PACKAGE}.ros.fake_robot_node:main',
            f'frontier-tree-sim = {PACKAGE}.tools.sim_cli:main',
            f'frontier-tree-bench = {PACKAGE}.tools.bench_cli:main',
            f'frontier-tree-record = {PACKAGE}.tools.bag_record:main',
            f'frontier-tree-replay = {PACKAGE}.tools.bag_replay:main',
            f'frontier-tree-carmen2bag = {PACKAGE}.tools.carmen2bag:main',
            f'frontier-tree-demo = {PACKAGE}.tools.demo:main',
        ],
    },
)
