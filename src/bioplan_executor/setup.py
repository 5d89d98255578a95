from glob import glob

from setuptools import find_packages, setup

package_name = 'bioplan_executor'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    package_data={package_name: ['data/*']},
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='bioplan team',
    maintainer_email='team@bioplan.invalid',
    description='Robot side: Panda model, base-pose sampling, IK along the limb path, the executor action, the mock Franka driver, the launcher and the operator client.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'executor = bioplan_executor.execution.node:main',
            'mock_franka_driver = bioplan_executor.driver.node:main',
            'robot_bench = bioplan_executor.bench.robot:main',
            'operator = bioplan_executor.operator.cli:main',
            'operator_gui = bioplan_executor.operator.app:main',
            'gui_bench = bioplan_executor.bench.gui:main',
            'graph_bench = bioplan_executor.bench.graph:main',
            'safety_fuzz = bioplan_executor.sim.fuzz:main',
            'launch_graph = bioplan_executor.launcher:main',
            'study = bioplan_executor.study.cli:main',
            'study_bench = bioplan_executor.study.bench:main',
        ],
    },
)
