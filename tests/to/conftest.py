import pytest
import torch


@pytest.fixture(scope="package", autouse=True)
def one_torch_thread():
    """The solvers' tensors are small: on a shared 2-core machine, intra-op threads only contend."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
