"""ament_python package definition for cnn_ibvs_ros."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'cnn_ibvs_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={PACKAGE + '.simulation': ['assets/*.xml', 'assets/*.png'],
                  PACKAGE + '.learning': ['models/*.pt']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
        ('share/' + PACKAGE + '/urdf', glob('urdf/*.urdf')),
        ('share/' + PACKAGE + '/models', glob(PACKAGE + '/learning/models/*.pt')),
    ],
    # As in every ament_python package, run-time dependencies are declared in package.xml
    # (rosdep keys) and, for the pip route, in requirements.txt / requirements-ros.txt.
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='cnn_ibvs_ros maintainers',
    maintainer_email='maintainers@cnn-ibvs-ros.invalid',
    description='Two-stream CNN image-based visual servoing for a simulated Yaskawa MH5.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'mh5_sim = cnn_ibvs_ros.nodes.sim_node:main',
            'pose_estimator = cnn_ibvs_ros.nodes.pose_estimator_node:main',
            'servo_controller = cnn_ibvs_ros.nodes.servo_controller_node:main',
            'cnn_ibvs = cnn_ibvs_ros.tools.cli:main',
        ],
    },
)
