from glob import glob

from setuptools import find_packages, setup

package_name = 'bioplan_planner'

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
    description='Biomechanically safe limb trajectory planning: OMPL BIT* then SciPy SLSQP, the planner node and its benchmark.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'planner = bioplan_planner.planner_node:main',
            'plan_bench = bioplan_planner.plan_bench:main',
        ],
    },
)
