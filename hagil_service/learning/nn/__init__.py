"""Networks: HagilNet, the MLP of the paper."""

from hagil_service.learning.nn.hagilnet import HagilNet, NetConfig

__all__ = ["HagilNet", "NetConfig"]
